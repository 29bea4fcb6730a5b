import math

import pytest

from sb3_dbrm import DBRM, PNormDBRM


@pytest.mark.parametrize("p", [0.5, 0, -2, math.nan, math.inf, "10", True])
def test_bad_p(p):
    with pytest.raises(ValueError, match=r"`p` must be a finite number >= 1"):
        PNormDBRM("MlpPolicy", "CartPole-v1", p=p)


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
@pytest.mark.parametrize("weight", [-0.1, 1.5, math.nan])
def test_bad_residual_weight(model_class, weight):
    with pytest.raises(ValueError, match=r"`residual_weight` must be in \[0, 1\]"):
        model_class("MlpPolicy", "CartPole-v1", residual_weight=weight)


def test_bad_loss():
    with pytest.raises(ValueError, match=r"`loss` must be one of \('squared', 'huber'\)"):
        DBRM("MlpPolicy", "CartPole-v1", loss="l1")


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
@pytest.mark.parametrize("name,value", [("tau", 1.0), ("target_update_interval", 500)])
def test_target_network_parameters_are_rejected(model_class, name, value):
    with pytest.raises(ValueError, match=f"no target network: `{name}` must be None"):
        model_class("MlpPolicy", "CartPole-v1", **{name: value})


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_continuous_actions_are_rejected(model_class):
    with pytest.raises(AssertionError, match=r"only supports .*Discrete"):
        model_class("MlpPolicy", "Pendulum-v1")
