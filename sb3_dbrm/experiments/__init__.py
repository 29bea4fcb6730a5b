"""Experiments of the thesis: YAML sweep specs and the resumable runner behind ``python -m sb3_dbrm run``."""

from sb3_dbrm.experiments.spec import DatasetConfig, RunConfig, SpecError, SweepSpec, load_spec, parse_spec
from sb3_dbrm.experiments.sweep import SweepReport, run_sweep, run_sweeps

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
