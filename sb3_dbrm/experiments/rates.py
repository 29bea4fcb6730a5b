"""
The rates the planned compute (:mod:`~sb3_dbrm.experiments.plan`) counts steps at, measured once on a 2-core
machine, and a fleet's rate at any size (:func:`fleet_rate`).
"""

import numpy as np

# Measured on this 2-core machine, one torch thread per task, at the thesis settings (64-64 tanh, batch 32, one
# gradient step per env step), from the README: "Fleet throughput" (python benchmarks/fleet.py --rounds 2, the mean
# over CartPole, Acrobot and MountainCar), "Throughput" (PNormDBRM at 592/637 of DBRM's rate) and DSBRM's cost
# (510 env steps/s). Online: agent-steps per second (each an env step and a gradient step); offline: gradient
# steps per second. Fleets: the total over their K members, by K.
# Double DQN is counted at DQN's rates (not measured; one more forward pass of the online network per update).
SB3_ONLINE_RATE = {"dqn": 561.0, "double_dqn": 561.0, "dbrm": 617.0, "pnorm_dbrm": 574.0, "dsbrm": 510.0}
SB3_OFFLINE_RATE = {"dqn": 727.0, "double_dqn": 727.0, "dbrm": 875.0, "pnorm_dbrm": 813.0}
FLEET_ONLINE_RATE = {1: 780.0, 8: 4512.0, 32: 9914.0, 128: 12995.0}
FLEET_OFFLINE_RATE = {1: 1304.0, 8: 6187.0, 32: 12990.0, 128: 16690.0}
# a fleet of 10 collecting a dataset with a trained policy, nothing learned (benchmarks/fleet_collect.py, the
# README's "Fleet throughput"): agent-steps per second, all members together; learning collectors run at
# FLEET_ONLINE_RATE
FLEET_ACTING_RATE = 62_939.0
# a plan longer than this (at the rates above) is scaled by this machine's speed now, measured in a few seconds
SPEED_CHECK_ABOVE = 15 * 60.0


def fleet_rate(rates: dict[int, float], members: int) -> float:
    """
    A fleet's rate, interpolated between the measured fleet sizes on log scales (the end ones beyond them).

    :param rates: measured rate by number of members (:data:`FLEET_ONLINE_RATE`, :data:`FLEET_OFFLINE_RATE`)
    :param members: the fleet's members
    :return: steps per second, all members together
    """
    sizes = sorted(rates)
    return float(np.exp(np.interp(np.log(members), np.log(sizes), np.log([rates[size] for size in sizes]))))
