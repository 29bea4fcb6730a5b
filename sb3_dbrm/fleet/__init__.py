"""
The fleet engine: K independent agents trained in lockstep in one process.

Which module does what:

- ``fleet``: :class:`Fleet`, the public class, built in layers, one module each: ``settings`` (the arguments
  checked, the SB3 class's reading of the hyperparameters, the construction), ``update`` (the gradient step),
  ``resume`` (checkpoints and resuming), ``loops`` (``learn`` and ``learn_offline``), ``restore`` (each member's
  best-checkpoint restore at the end of an online run, its state in ``best_checkpoint``) and ``export`` (members as
  SB3 models, ``save``).
- ``networks`` (the stacked Q-networks), ``adam`` (their K Adams), ``backprop`` (the gradient by hand),
  ``buffers`` (replay buffers and each member's random streams), ``envs`` (the batched environments, one module
  per environment), ``evaluation``, ``logs``, ``progress`` and ``checkpoint_files`` (the run's files),
  ``collect`` (datasets collected by a fleet).
"""

from sb3_dbrm.fleet.collect import collect_datasets
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.fleet import Fleet

__all__ = ["Fleet", "FleetEvaluation", "collect_datasets"]
