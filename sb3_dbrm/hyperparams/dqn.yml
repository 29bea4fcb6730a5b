# Q-learning (SB3's DQN), the thesis's baseline, with the settings of Section 4.1, so that both arms of the
# comparison come from this project's files. rl-zoo3 ships its own (tuned) dqn.yml, which stays the default
# for --algo dqn; take this one with
#   python -m sb3_dbrm.zoo train --algo dqn --env CartPole-v1 -conf "$(python -m sb3_dbrm.zoo hyperparams-path dqn)"
# (or `-conf hyperparams/dqn.yml` from a clone of the repository).
#
# From the thesis:
#   policy_kwargs        two hidden layers of 64, tanh, dbrm_thesis.yml's network    (4.1.2)
#   exploration_*        epsilon-greedy, 0.1 -> 0.02, "linearly interpolated during training",
#                        i.e. over the whole run: exploration_fraction 1.0           (4.1.3)
#   buffer_size          50 000 most recent samples                                  (4.1.4)
#   batch_size           32                                                          (4.1.4)
#   learning_rate        5e-4, Adam (SB3's default optimizer)                        (4.1.4)
#   gamma                0.99                                                        (4.1.4)
#   learning_starts      1 000 samples                                               (4.1.4)
#   target_update_interval 500, tau 1.0: the target network is copied every 500 steps (4.1.4); SB3 counts
#                        environment steps from the start, the thesis training steps (the same with one
#                        update per step, up to the 1 000 steps before learning starts)
#   Huber loss           "similar to popular implementations" (4.1.4): SB3's DQN loss, not a setting
# Our choices (the thesis does not say):
#   train_freq 1, gradient_steps 1   one update per environment step
#   max_grad_norm 10                 SB3's default for DQN, kept for every arm; the thesis mentions no clipping
#   n_timesteps 100 000              the run length is ambiguous: evaluating "every 3000 (or 6000) steps,
#                                    11 times" suggests 30k or 60k training steps, without saying which env
#                                    had which; 100k covers both and is the scale of rl-zoo3's DQN budgets
#                                    (50k CartPole, 100k Acrobot, 120k MountainCar). Override with -n.
#   noisy ids                        same settings; noise_level is the experiment's variable (Section 4.2),
#                                    given with --env-kwargs noise_level:0.2 (the env's default otherwise)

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
  target_update_interval: 500
  tau: 1.0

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
