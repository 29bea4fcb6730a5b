"""
``python -m sb3_dbrm run SPEC``: run a sweep's grid in parallel, resumably (the runner:
:mod:`~sb3_dbrm.experiments.runner`). See ``docs/experiments.md``.
"""

import argparse
import os
import sys

from sb3_dbrm.common.checks import int_at_least, output_folder
from sb3_dbrm.experiments.executors import EXECUTORS
from sb3_dbrm.experiments.runner import DEFAULT_ENGINE, ENGINES, run_sweep
from sb3_dbrm.experiments.spec import load_spec
from sb3_dbrm.experiments.spec_checks import SpecError


def main(argv: list[str] | None = None) -> int:
    """
    Command line: ``python -m sb3_dbrm run SPEC [--out DIR] [--workers N] [--executor process|ray] [--address A]``.

    :param argv: arguments (without the command)
    :return: exit status: 0 when every run finished, 1 when some failed, 2 for a bad spec or arguments
    """
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dbrm run",
        description="Run a sweep's grid of runs in parallel, resumably (see docs/experiments.md).",
    )
    parser.add_argument("spec", help="the sweep's YAML spec")
    parser.add_argument("--out", type=output_folder, default="results", help="output root (default: results)")
    parser.add_argument(
        "--workers", type=int_at_least(1), default=os.cpu_count() or 1, help="parallel runs (default: CPU count)"
    )
    parser.add_argument("--executor", choices=EXECUTORS, default="process", help="local process pool (default) or Ray")
    parser.add_argument("--address", default=None, help="Ray cluster address, auto or HOST:PORT (default: a local Ray)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar nor per-run lines")
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default=DEFAULT_ENGINE,
        help=f"fleet: runs that can share a fleet train in lockstep in one process; sb3: one model per run "
        f"(default: {DEFAULT_ENGINE})",
    )
    args = parser.parse_args(argv)
    if args.address is not None and args.executor != "ray":
        parser.error("--address is for --executor ray")
    if args.executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            print("error: --executor ray needs Ray: pip install 'sb3-dbrm[ray]'", file=sys.stderr)
            return 2
    try:
        spec = load_spec(args.spec)
        report = run_sweep(
            spec, args.out, args.workers, args.executor, args.address, progress=not args.no_progress, engine=args.engine
        )
    except SpecError as error:  # raised before anything is written
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 1 if report.failed else 0
