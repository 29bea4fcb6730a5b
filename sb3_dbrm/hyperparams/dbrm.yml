# DBRM at the class defaults: the default file of `python -m sb3_dbrm.zoo train --algo dbrm` (`-conf` names another).
#
# Every hyperparameter is the class default (DBRM("MlpPolicy", env)): the defaults study's choice (docs/defaults.md,
# results/defaults2/REPORT.md), which keeps most of the thesis's training settings and adds a dueling Q-head to the
# thesis's 64-64 tanh network, deepq's exploration schedule and minibatches of 128. The entries name only the policy
# and the budget, so they follow the class defaults.
# Our choices:
#   n_timesteps          rl-zoo3's tuned-DQN budgets: 50k CartPole, 100k Acrobot, 120k MountainCar (the noisy ids
#                        the same). Override with -n.
# The thesis's own settings (Section 4.1): dbrm_thesis.yml beside this file, with
#   -conf "$(python -m sb3_dbrm.zoo hyperparams-path dbrm_thesis)"

CartPole-v1: &cartpole
  policy: MlpPolicy
  n_timesteps: !!float 5e4

Acrobot-v1: &acrobot
  policy: MlpPolicy
  n_timesteps: !!float 1e5

MountainCar-v0: &mountaincar
  policy: MlpPolicy
  n_timesteps: !!float 1.2e5

sb3_dbrm/NoisyCartPole-v1: *cartpole

sb3_dbrm/NoisyAcrobot-v1: *acrobot

sb3_dbrm/NoisyMountainCar-v0: *mountaincar
