"""
Experiments of the thesis: YAML sweep specs and the resumable runner behind ``python -m sb3_dbrm run``, and the
reproduction of the thesis behind ``python -m sb3_dbrm reproduce``.

Which module does what:

- The spec: ``spec`` (the YAML read, its grid expanded: :func:`load_spec`, :func:`parse_spec`), ``spec_checks`` (the
  algorithms a spec names and the checks of its values, :class:`SpecError`) and ``configs`` (what it expands to:
  :class:`RunConfig`, :class:`DatasetConfig`, :class:`SweepSpec`).
- The runner: ``sweep`` (the ``run`` command), ``runner`` (:func:`run_sweep`, :func:`run_sweeps`), ``tasks`` (its
  tasks, their order, and its schedule simulated), ``executors`` (where tasks run: this process, worker processes
  or Ray), ``pool`` (the worker processes), ``runs`` (one run or dataset as a worker runs it), ``fleet_runs`` and
  ``fleet_datasets`` (runs trained and datasets collected by one fleet), ``storage`` (the task folders: locks, done
  marks, atomic writes) and ``results`` (the tidy results).
- The reproduction: ``reproduce`` (the ``reproduce`` command), ``profiles`` (the thesis's experiments as sweeps,
  resized by a profile), ``reproduction_runs`` (its sweeps trained, their finished runs read), ``reproduction`` (a
  section per experiment, and the analyses beside the sweeps), ``settings`` (its settings as the report states
  them), ``record`` and ``tables`` (the committed record, read back by schema), ``plan``, ``plan_table``, ``rates``
  and ``speed`` (the planned compute, as printed, the rates it counts at, and this machine's speed now).
"""

from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig, SweepSpec
from sb3_dbrm.experiments.runner import SweepReport, run_sweep, run_sweeps
from sb3_dbrm.experiments.spec import load_spec, parse_spec
from sb3_dbrm.experiments.spec_checks import SpecError

__all__ = [
    "DatasetConfig",
    "RunConfig",
    "SpecError",
    "SweepReport",
    "SweepSpec",
    "load_spec",
    "parse_spec",
    "run_sweep",
    "run_sweeps",
]
