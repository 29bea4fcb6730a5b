"""The keyword arguments a reproduction run builds its algorithm with: the thesis's settings under the spec's."""

from typing import Any

from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS
from sb3_dbrm.dbrm import DBRM


def thesis_settings(algo_class: type, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    The keyword arguments a reproduction run gives its algorithm: the thesis's settings where ``hyperparams``
    leaves a key out, for DBRM and its subclasses (PNormDBRM, DSBRM), whose class defaults are not the thesis's.

    Q-learning's arms (SB3's DQN, Double DQN) are returned as given: the specs write their settings out in full,
    and the SB3 classes keep SB3's defaults. A ``policy_kwargs`` that is given replaces the thesis's as a whole,
    as it replaces a class default.

    :param algo_class: the algorithm's class
    :param hyperparams: the spec's keyword arguments
    :return: the keyword arguments to build the algorithm with
    """
    if issubclass(algo_class, DBRM):
        return {**THESIS_HYPERPARAMS, **hyperparams}
    return dict(hyperparams)
