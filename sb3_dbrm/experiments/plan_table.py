"""
The planned compute as ``reproduce`` prints it before it starts (:func:`plan_text`): a line per sweep of what is
left and when it should be done, the total, and the rates it was counted at.
"""

import os

from sb3_dbrm.experiments.plan import SweepPlan
from sb3_dbrm.experiments.speed import SPEED_MEMBERS, Speed
from sb3_dbrm.reports.sections import steps_text


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 90 * 60 else f"{seconds / 3600:.1f} h"


def plan_text(plans: list[SweepPlan], experiments: list[str], workers: int, engine: str, speed: Speed | None = None) -> str:
    """
    The planned compute as the command prints it before it starts: per sweep and in total.

    :param plans: the output of :func:`plan`
    :param experiments: the experiments asked for (those without a sweep of their own are named below the table)
    :param workers: parallel tasks
    :param engine: ``fleet`` or ``sb3``
    :param speed: the speed the plans were scaled by, measured just before (``None``: the measured rates as they are)
    :return: the text
    """
    parallel = max(1, min(workers, os.cpu_count() or 1))
    header = ("experiment", "sweep", "runs done", "agent-steps", "gradient steps", "datasets", "done after")
    rows = [
        (
            p.experiment,
            p.sweep,
            f"{p.n_done} of {p.n_runs}",
            steps_text(p.agent_steps),
            steps_text(p.gradient_steps),
            str(p.n_datasets),
            _duration(p.finish),
        )
        for p in plans
    ]
    total = (
        "total",
        "",
        f"{sum(p.n_done for p in plans)} of {sum(p.n_runs for p in plans)}",
        steps_text(sum(p.agent_steps for p in plans)),
        steps_text(sum(p.gradient_steps for p in plans)),
        str(sum(p.n_datasets for p in plans)),
        _duration(max((p.finish for p in plans), default=0.0)),
    )
    widths = [max(len(row[i]) for row in (header, *rows, total)) for i in range(len(header))]

    def line(cells: tuple[str, ...]) -> str:
        # names to the left, numbers to the right
        padded = (
            cell.ljust(width) if i < 2 else cell.rjust(width)
            for i, (cell, width) in enumerate(zip(cells, widths, strict=True))
        )
        return "  ".join(padded).rstrip()

    if speed is None:
        rates = '(README, "Fleet throughput"); evaluations and the load of other jobs not counted.'
    else:
        online = ""
        if speed.online_rate is not None:
            online = (
                f" and {speed.online_factor:.2f} online ({speed.online_rate:,.0f} agent-steps/s learning against"
                f" {speed.online_reference:,.0f})"
            )
        rates = (
            f'(README, "Fleet throughput") times {speed.factor:.2f} offline{online}, this machine\'s speed now, other'
            f" jobs' load included (a DBRM fleet of {SPEED_MEMBERS} made {speed.rate:,.0f} updates/s offline just now"
            f" against {speed.reference:,.0f} then); evaluations not counted."
        )
    resumed = sum(p.resumed for p in plans)
    if resumed:
        rates += (
            f"\n{resumed} fleet{' resumes' if resumed == 1 else 's resume'} from {'its' if resumed == 1 else 'their'}"
            " checkpoints: their steps and times are what is left of them."
        )
    lines = [
        f"Planned compute ({engine} engine, {parallel} task{'s' if parallel > 1 else ''} at a time): an estimate, at the"
        " rates measured on a 2-core machine",
        rates,
        'The sweeps run together, on one pool of workers: "done after" is when each one\'s last task is expected to end.',
        line(header),
        *(line(row) for row in rows),
        line(total),
    ]
    others = {"chain": "tabular, seconds", "drift": "analysis of the onpolicy and offline models, minutes"}
    lines += [f"{name}: {others[name]}" for name in experiments if name in others]
    return "\n".join(lines)
