# DBRM with the settings of the thesis, Section 4.1 ("On-policy experiments in deterministic environments").
# Not the zoo's default for `--algo dbrm` (that is dbrm.yml, the class defaults): take it with
#   python -m sb3_dbrm.zoo train --algo dbrm --env Acrobot-v1 -conf "$(python -m sb3_dbrm.zoo hyperparams-path dbrm_thesis)"
# (or `-conf hyperparams/dbrm_thesis.yml` from a clone of the repository). The same as
# DBRM("MlpPolicy", env, **sb3_dbrm.common.thesis.THESIS_HYPERPARAMS).
#
# From the thesis:
#   policy_kwargs        two hidden layers of 64, tanh                               (4.1.2)
#   exploration_*        epsilon-greedy, 0.1 -> 0.02, "linearly interpolated during training",
#                        i.e. over the whole run: exploration_fraction 1.0           (4.1.3)
#   buffer_size          50 000 most recent samples                                  (4.1.4)
#   batch_size           32                                                          (4.1.4)
#   learning_rate        5e-4, Adam (SB3's default optimizer)                        (4.1.4)
#   gamma                0.99                                                        (4.1.4)
#   learning_starts      1 000 samples                                               (4.1.4)
#   loss                 squared, "to avoid undesired disconnections from the theory" (4.1.4)
#                        (no target network: DBRM rejects tau and target_update_interval)
# Our choices (the thesis does not say):
#   train_freq 1, gradient_steps 1   one update per environment step
#   max_grad_norm 10                 SB3's default for DQN, kept for both arms; the thesis mentions no clipping
#   n_timesteps 100 000              the run length is ambiguous: evaluating "every 3000 (or 6000) steps,
#                                    11 times" suggests 30k or 60k training steps, without saying which env
#                                    had which; 100k covers both and is the scale of rl-zoo3's DQN budgets
#                                    (50k CartPole, 100k Acrobot, 120k MountainCar). Override with -n.
#   noisy ids                        same settings; noise_level is the experiment's variable (Section 4.2),
#                                    given with --env-kwargs noise_level:0.2 (the env's default otherwise)
# The Q-learning baseline with the same settings is dqn.yml beside this file; pnorm_dbrm_thesis.yml is DBRM with
# the p-norm objective of Section 4.3.

CartPole-v1: &thesis
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  learning_rate: !!float 5e-4
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 32
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_fraction: 1.0
  exploration_initial_eps: 0.1
  exploration_final_eps: 0.02
  max_grad_norm: 10
  loss: squared

Acrobot-v1:
  <<: *thesis
  n_timesteps: !!float 1e5

MountainCar-v0:
  <<: *thesis
  n_timesteps: !!float 1e5

sb3_dbrm/NoisyCartPole-v1:
  <<: *thesis
  n_timesteps: !!float 1e5

sb3_dbrm/NoisyAcrobot-v1:
  <<: *thesis
  n_timesteps: !!float 1e5

sb3_dbrm/NoisyMountainCar-v0:
  <<: *thesis
  n_timesteps: !!float 1e5
