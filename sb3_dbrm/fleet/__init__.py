"""The fleet engine: K independent agents trained in lockstep in one process."""

from sb3_dbrm.fleet.collect import collect_datasets
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.fleet import Fleet

__all__ = ["Fleet", "FleetEvaluation", "collect_datasets"]
