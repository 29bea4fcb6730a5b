"""
The rl-zoo3 bridge: DBRM, PNormDBRM, DSBRM and Double DQN as rl-zoo3 algorithms, with this project's hyperparameter
files (each class's defaults; the thesis's settings in the ``*_thesis.yml`` files and ``dqn.yml``).

Importing this package registers ``dbrm``, ``pnorm_dbrm``, ``dsbrm`` and ``double_dqn`` in ``rl_zoo3.ALGOS``
and their search spaces; ``python -m sb3_dbrm.zoo train --algo dbrm --env CartPole-v1`` runs rl-zoo3's ``train`` with them.

Which module does what: ``cli`` (the commands), ``exp_manager`` (rl-zoo3's ExperimentManager with this project's
files and checks), ``registry``, ``samplers`` (the search spaces), ``validation`` (the checks of an entry);
``train -optimize --engine fleet``: ``fleet_trials`` (a trial as one fleet of seeds, its score, its seeds),
``fleet_study`` (the optimize loop, the budget), ``study_report`` (the CSV, plots and export of a study) and
``heldout`` (the winners on the held-out seeds, compared). These four need the ``experiments`` extra.
"""

from sb3_dbrm.zoo.exp_manager import ZooExperimentManager
from sb3_dbrm.zoo.registry import HYPERPARAMS_DIR, ZOO_ALGOS, hyperparams_path, register_algos
from sb3_dbrm.zoo.validation import ZooConfigError

__all__ = ["HYPERPARAMS_DIR", "ZOO_ALGOS", "ZooConfigError", "ZooExperimentManager", "hyperparams_path", "register_algos"]

register_algos()
