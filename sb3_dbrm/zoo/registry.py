"""This project's algorithms, search spaces and hyperparameter files, registered with rl-zoo3."""

from pathlib import Path

from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_dbrm.dbrm import DBRM
from sb3_dbrm.double_dqn import DoubleDQN
from sb3_dbrm.dsbrm import DSBRM
from sb3_dbrm.pnorm_dbrm import PNormDBRM
from sb3_dbrm.zoo.samplers import convert_dbrm_params, sample_dbrm_params, sample_pnorm_dbrm_params

# Shipped inside the package (the repository's top-level ``hyperparams/`` links here)
HYPERPARAMS_DIR = Path(__file__).resolve().parent.parent / "hyperparams"

# rl-zoo3 name -> algorithm; their default hyperparameter file is HYPERPARAMS_DIR / "<name>.yml"
ZOO_ALGOS: dict[str, type[BaseAlgorithm]] = {
    "dbrm": DBRM,
    "pnorm_dbrm": PNormDBRM,
    "dsbrm": DSBRM,
}
# rl-zoo3 name -> algorithm with no hyperparameter file here: it takes DQN's (-conf "$(sb3-dbrm-zoo hyperparams-path dqn)")
EXTRA_ALGOS: dict[str, type[BaseAlgorithm]] = {"double_dqn": DoubleDQN}


def register_algos() -> None:
    """Add DBRM, PNormDBRM, DSBRM and DoubleDQN to rl-zoo3's algorithms, search spaces and trial-parameter converters."""
    ALGOS.update(ZOO_ALGOS)
    ALGOS.update(EXTRA_ALGOS)
    # DSBRM searches DBRM's space (it has DBRM's parameters, less ``loss``, which DBRM's space does not sample)
    HYPERPARAMS_SAMPLER.update({"dbrm": sample_dbrm_params, "pnorm_dbrm": sample_pnorm_dbrm_params})
    HYPERPARAMS_SAMPLER["dsbrm"] = sample_dbrm_params
    HYPERPARAMS_CONVERTER.update({name: convert_dbrm_params for name in ("dbrm", "pnorm_dbrm", "dsbrm")})
    # Double DQN searches DQN's space
    HYPERPARAMS_SAMPLER["double_dqn"] = HYPERPARAMS_SAMPLER["dqn"]
    HYPERPARAMS_CONVERTER["double_dqn"] = HYPERPARAMS_CONVERTER["dqn"]


def hyperparams_path(algo: str) -> Path:
    """
    This project's hyperparameter file for an algorithm.

    :param algo: ``dbrm``, ``pnorm_dbrm``, ``dsbrm`` or ``dqn`` (the thesis's Q-learning baseline), or ``dbrm_tuned``
        (the tuned DBRM profile, beyond the thesis; train it with ``--algo dbrm -conf``)
    :return: the path of ``<algo>.yml`` inside the installed package
    """
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.is_file():
        available = sorted(p.stem for p in HYPERPARAMS_DIR.glob("*.yml"))
        raise ValueError(f"no hyperparameter file for {algo!r} in this project; there are: {', '.join(available)}")
    return path
