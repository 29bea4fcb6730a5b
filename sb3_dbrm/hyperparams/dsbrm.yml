# DSBRM at the class defaults: the default file of `python -m sb3_dbrm.zoo train --algo dsbrm` (`-conf` names another).
#
# Every hyperparameter is the class default (DSBRM("MlpPolicy", env)), which are DBRM's (docs/defaults.md: DSBRM takes
# DBRM's decision; on a deterministic env its second sample is the first). The zoo command wraps each training env in
# sb3_dbrm.wrappers.DoubleSampleWrapper inside Monitor. The entries name only the policy and the budget.
# Our choices:
#   n_timesteps          rl-zoo3's tuned-DQN budgets: 50k CartPole, 100k Acrobot, 120k MountainCar (the noisy ids
#                        the same). Override with -n.
# The thesis's own settings (Section 4.1): dsbrm_thesis.yml beside this file, with
#   -conf "$(python -m sb3_dbrm.zoo hyperparams-path dsbrm_thesis)"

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
