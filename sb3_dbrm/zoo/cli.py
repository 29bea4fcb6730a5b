"""
``python -m sb3_dbrm.zoo COMMAND [rl-zoo3 flags]`` (console script ``sb3-dbrm-zoo``).

Runs rl-zoo3's own scripts with ``dbrm``, ``pnorm_dbrm``, ``dsbrm`` and ``double_dqn`` registered as algorithms, this
project's YAML files as their default hyperparameters, and ``sb3_dbrm`` imported (so its env ids
are registered, as ``--gym-packages sb3_dbrm`` would). Every rl-zoo3 flag keeps its meaning.
"""

import argparse
import contextlib
import difflib
import functools
import importlib
import io
import os
import re
import runpy
import shlex
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym

import sb3_dbrm  # noqa: F401  (registers the sb3_dbrm/... env ids)
from sb3_dbrm.common.extras import missing_module_message
from sb3_dbrm.zoo.registry import HYPERPARAMS_DIR, hyperparams_path, register_algos
from sb3_dbrm.zoo.validation import ZooConfigError, check_env_kwargs

PROG = "sb3-dbrm-zoo"

USAGE = f"""usage: {PROG} COMMAND [rl-zoo3 flags]   (or: python -m sb3_dbrm.zoo COMMAND ...)

commands (rl-zoo3's scripts, with dbrm, pnorm_dbrm, dsbrm and double_dqn registered; COMMAND -h for the flags):
  train             train, or search hyperparameters with -optimize
                    (plus --engine fleet --seeds-per-trial N: each trial one fleet of N seeds)
  enjoy             run a trained agent
  record_video      record a video of a trained agent
  plot_train        plot training curves        (plus --savefig PATH: save instead of showing)
  all_plots         plot evaluation results     (plus --savefig PATH)
  plot_from_file    plot all_plots' saved data  (plus --savefig PATH)
  hyperparams-path  print the path of this project's hyperparameter file for an algorithm:
                    -conf "$({PROG} hyperparams-path dqn)" trains the thesis's Q-learning baseline
  study-report      the report of fleet studies from their storage, and a YAML of their best trials
  heldout           train a hyperparameter entry on the held-out seeds on the fleet, one final return per seed
  heldout-report    compare the held-out returns of two arms per env (IQM, CIs, tests, verdicts)
"""

ENGINE_HELP = """additions of sb3-dbrm-zoo to train (rl-zoo3's flags follow):
  --engine {sb3,fleet}  sb3 (default): rl-zoo3's own trials; fleet (with -optimize): each trial trains one fleet
                        of --seeds-per-trial seeds in lockstep, scored by the IQM of their final evaluations
  --seeds-per-trial N   seeds of each trial's fleet (>= 1, default 16; --engine fleet only)
"""
DEFAULT_SEEDS_PER_TRIAL = 16


@contextlib.contextmanager
def _replaced(owner: Any, name: str, value: Any) -> Iterator[None]:
    old = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, old)


def _run_script(command: str, args: list[str], script: Callable[[], Any]) -> int:
    # rl-zoo3's scripts parse sys.argv themselves
    with _replaced(sys, "argv", [f"{PROG} {command}", *args]):
        script()
    return 0


def _evaluated(flag: str, items: list[str]) -> dict[str, Any]:
    """rl-zoo3's ``key:value`` flags (``StoreDict``: each value is evaluated as Python), refused one by one."""
    values: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition(":")
        if not sep or not key.isidentifier():
            raise ZooConfigError(f"{flag} {item}: expected key:value, e.g. noise_level:0.2")
        try:
            values[key] = eval(text)  # as rl-zoo3 does
        except Exception as error:
            raise ZooConfigError(
                f"{flag} {item}: the value {text!r} is not a Python expression ({type(error).__name__}: {error}); "
                f"a string needs quotes: {key}:\"'{text}'\""
            ) from None
    return values


def _check_env(args: list[str]) -> None:
    """
    Refuse an env id that is not registered, or env keyword arguments it does not take, before rl-zoo3 starts
    (exact ``--env`` flags only).
    """
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--env")
    parser.add_argument("--gym-packages", nargs="+", default=[])
    for flag in ("--env-kwargs", "--eval-env-kwargs", "-params", "--hyperparams"):
        parser.add_argument(flag, nargs="+", default=[])
    known, _ = parser.parse_known_args(args)
    for module in known.gym_packages:
        importlib.import_module(module)
    _evaluated("-params", known.params + known.hyperparams)
    env_kwargs = [
        _evaluated(flag, items)
        for flag, items in (("--env-kwargs", known.env_kwargs), ("--eval-env-kwargs", known.eval_env_kwargs))
    ]
    if known.env is None:
        return
    if known.env in gym.registry:
        for flag, kwargs in zip(("--env-kwargs", "--eval-env-kwargs"), env_kwargs, strict=True):
            if kwargs:
                check_env_kwargs(known.env, kwargs, flag)
        return
    close = difflib.get_close_matches(known.env, list(gym.registry), n=3)
    ours = sorted(env_id for env_id in gym.registry if env_id.startswith("sb3_dbrm/"))
    message = f"env id {known.env!r} is not registered"
    if close:
        message += f"; did you mean {' or '.join(map(repr, close))}?"
    if ours:
        message += f" (this project's ids: {', '.join(ours)})"
    raise ZooConfigError(message)


def _check_agent(args: list[str]) -> None:
    """Refuse, for ``enjoy`` and ``record_video``, a run length or a log folder without the trained agent."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("-f", "--folder", default="rl-trained-agents")
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--exp-id", type=int, default=0)
    parser.add_argument("-n", "--n-timesteps", type=int, default=1000)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--load-best", action="store_true")
    parser.add_argument("--load-checkpoint")
    parser.add_argument("--load-last-checkpoint", action="store_true")
    known, _ = parser.parse_known_args(args)
    for flag, value in (("-n/--n-timesteps", known.n_timesteps), ("--n-envs", known.n_envs)):
        if value < 1:
            raise ZooConfigError(f"{flag} must be an integer >= 1 (got {value})")
    if "rl-trained-agents" in known.folder:
        return  # rl-zoo3 downloads those from its hub
    from rl_zoo3.utils import EnvironmentName, get_model_path

    try:
        with contextlib.redirect_stdout(io.StringIO()):
            get_model_path(
                known.exp_id,
                known.folder,
                known.algo,
                EnvironmentName(known.env),
                known.load_best,
                known.load_checkpoint,
                known.load_last_checkpoint,
            )
    except (AssertionError, ValueError) as error:
        hint = "" if os.path.isdir(known.folder) else f"-f {known.folder}: no such folder; "
        raise ZooConfigError(
            f"{hint}no trained {known.algo} agent for {known.env} there ({error}); "
            f"train one first: {PROG} train --algo {known.algo} --env {known.env} -f {known.folder}"
        ) from None


def _engine_flags(args: list[str]) -> tuple[str, int, list[str]]:
    """``--engine`` and ``--seeds-per-trial``, checked, and the flags left for rl-zoo3."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--engine", default="sb3")
    parser.add_argument("--seeds-per-trial")
    known, rest = parser.parse_known_args(args)
    if known.engine not in ("sb3", "fleet"):
        raise ZooConfigError(f"--engine must be sb3 or fleet (got {known.engine!r})")
    if known.seeds_per_trial is None:
        return known.engine, DEFAULT_SEEDS_PER_TRIAL, rest
    if known.engine != "fleet":
        raise ZooConfigError("--seeds-per-trial sets the seeds of a fleet's trial: it needs --engine fleet")
    try:
        seeds_per_trial = int(known.seeds_per_trial)
    except ValueError:
        raise ZooConfigError(f"--seeds-per-trial must be an integer >= 1 (got {known.seeds_per_trial!r})") from None
    if seeds_per_trial < 1:
        raise ZooConfigError(f"--seeds-per-trial must be an integer >= 1 (got {seeds_per_trial})")
    return known.engine, seeds_per_trial, rest


def _check_fleet_command(args: list[str], seeds_per_trial: int) -> None:
    """Refuse a fleet study that cannot run: no -optimize, an algorithm or env the fleet lacks, a trained agent."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true")
    parser.add_argument("--algo", default="ppo")  # rl-zoo3's defaults
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-i", "--trained-agent", default="")
    known, _ = parser.parse_known_args(args)
    if not known.optimize_hyperparameters:
        raise ZooConfigError(
            "--engine fleet runs hyperparameter searches (-optimize), each trial a fleet of seeds; to train seeds on "
            f"the fleet without a search: {PROG} heldout, or python -m sb3_dbrm run SPEC --engine fleet"
        )
    if known.trained_agent:
        raise ZooConfigError("--engine fleet trains every trial from scratch: no -i/--trained-agent")
    from sb3_dbrm.zoo.fleet_trials import check_engine_args  # needs the experiments extra

    check_engine_args(known.algo, known.env, seeds_per_trial)


def train(args: list[str]) -> int:
    """
    rl-zoo3's ``train``, with :class:`~sb3_dbrm.zoo.exp_manager.ZooExperimentManager`, and ``--engine fleet``
    (:mod:`sb3_dbrm.zoo.fleet_study`) for ``-optimize``.
    """
    import rl_zoo3.train

    from sb3_dbrm.zoo.exp_manager import ZooExperimentManager

    if "-h" in args or "--help" in args:
        print(ENGINE_HELP)
    engine, seeds_per_trial, rest = _engine_flags(args)
    _check_env(rest)
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("-i", "--trained-agent", default="")
    agent = parser.parse_known_args(rest)[0].trained_agent
    if agent and not (agent.endswith(".zip") and os.path.isfile(agent)):
        raise ZooConfigError(f"-i/--trained-agent {agent}: expected the path of a saved agent (an existing .zip file)")
    if engine == "fleet":
        _check_fleet_command(rest, seeds_per_trial)
    manager = functools.partial(
        ZooExperimentManager,
        engine=engine,
        seeds_per_trial=seeds_per_trial,
        command=f"python -m sb3_dbrm.zoo train {shlex.join(portable_args(args))}",
    )
    with _replaced(rl_zoo3.train, "ExperimentManager", manager):
        return _run_script("train", rest, rl_zoo3.train.train)


def portable_args(args: list[str], cwd: str | os.PathLike | None = None) -> list[str]:
    """
    A command's arguments as a study records them: an absolute path under the working directory (an argument, or a
    ``--flag=PATH`` value) made relative to it (``hyperparams-path`` prints absolute paths), so the command reruns from
    another clone and names no machine's folders.

    :param args: the arguments
    :param cwd: the directory they were given in (``None``: the current one)
    :return: the arguments
    """
    here = Path(cwd if cwd is not None else os.getcwd()).resolve()

    def relative(text: str) -> str:
        path = Path(text)
        if path.is_absolute() and path.resolve().is_relative_to(here):
            return path.resolve().relative_to(here).as_posix()
        return text

    portable = []
    for arg in args:
        flag, equals, value = arg.partition("=")
        portable.append(f"{flag}={relative(value)}" if equals and flag.startswith("-") else relative(arg))
    return portable


def enjoy(args: list[str]) -> int:
    """rl-zoo3's ``enjoy``."""
    import rl_zoo3.enjoy

    _check_env(args)
    _check_agent(args)
    return _run_script("enjoy", args, rl_zoo3.enjoy.enjoy)


def record_video(args: list[str]) -> int:
    """rl-zoo3's ``record_video`` (a ``__main__`` block there, so it runs as a module)."""
    _check_env(args)
    _check_agent(args)
    return _run_script("record_video", args, lambda: runpy.run_module("rl_zoo3.record_video", run_name="__main__"))


def _plot(command: str, args: list[str]) -> int:
    """rl-zoo3's plot script ``command``; with ``--savefig PATH`` its figures go to files instead of a window."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--savefig", type=Path)
    known, rest = parser.parse_known_args(args)
    if known.savefig is None:
        import rl_zoo3.plots

        return _run_script(command, rest, getattr(rl_zoo3.plots, command))

    import matplotlib

    matplotlib.use("Agg")
    import rl_zoo3.plots
    from matplotlib import pyplot as plt

    # only the figures this command makes: a process may hold others open (a notebook, an earlier call)
    before = set(plt.get_fignums())
    with _replaced(plt, "show", lambda *_, **__: None):
        _run_script(command, rest, getattr(rl_zoo3.plots, command))
    figures = [plt.figure(number) for number in plt.get_fignums() if number not in before]
    path: Path = known.savefig
    path.parent.mkdir(parents=True, exist_ok=True)
    for figure in figures:
        # One figure keeps the name given; several are told apart by their titles
        label = re.sub(r"[^A-Za-z0-9.-]+", "_", str(figure.get_label())).strip("_")
        target = path if len(figures) == 1 else path.with_name(f"{path.stem}-{label or figure.number}{path.suffix}")
        figure.savefig(target)
        print(f"Saved {target}")
        plt.close(figure)
    return 0


def print_hyperparams_path(args: list[str]) -> int:
    """Print this project's hyperparameter file for an algorithm (or their folder)."""
    algos = sorted(path.stem for path in HYPERPARAMS_DIR.glob("*.yml"))
    parser = argparse.ArgumentParser(prog=f"{PROG} hyperparams-path", description=print_hyperparams_path.__doc__)
    parser.add_argument("algo", nargs="?", choices=algos, help="algorithm; without it, the folder")
    algo = parser.parse_args(args).algo
    print(HYPERPARAMS_DIR if algo is None else hyperparams_path(algo))
    return 0


def study_report(args: list[str]) -> int:
    """The report of fleet studies (:mod:`sb3_dbrm.zoo.study_report`)."""
    from sb3_dbrm.zoo.study_report import main as report_main

    return report_main(args)


def heldout(args: list[str]) -> int:
    """An entry trained on the held-out seeds (:mod:`sb3_dbrm.zoo.heldout`)."""
    from sb3_dbrm.zoo.heldout import main as heldout_main

    _check_env(args)
    return heldout_main(args)


def heldout_report(args: list[str]) -> int:
    """The held-out comparison (:mod:`sb3_dbrm.zoo.heldout`)."""
    from sb3_dbrm.zoo.heldout import report_main

    return report_main(args)


COMMANDS: dict[str, Callable[[list[str]], int]] = {
    "train": train,
    "enjoy": enjoy,
    "record_video": record_video,
    "plot_train": lambda args: _plot("plot_train", args),
    "all_plots": lambda args: _plot("all_plots", args),
    "plot_from_file": lambda args: _plot("plot_from_file", args),
    "hyperparams-path": print_hyperparams_path,
    "study-report": study_report,
    "heldout": heldout,
    "heldout-report": heldout_report,
}


def main(argv: list[str] | None = None) -> int:
    """
    Run one zoo command.

    :param argv: the command and its flags (default: ``sys.argv[1:]``)
    :return: the exit status: 0, or 2 for a refused command line or hyperparameter entry
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    command, args = argv[0], argv[1:]
    if command not in COMMANDS:
        print(USAGE, file=sys.stderr)
        close = difflib.get_close_matches(command, list(COMMANDS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        print(f"{PROG}: error: unknown command {command!r}{hint}; one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    register_algos()
    try:
        return COMMANDS[command](args)
    except ZooConfigError as error:
        print(f"{PROG} {command}: error: {error}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:  # an optional extra not installed (seaborn for the plots, ...)
        print(f"{PROG} {command}: error: {missing_module_message(error, f'{PROG} {command}')}", file=sys.stderr)
        return 2
