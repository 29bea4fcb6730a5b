# DSBRM (Bellman residual minimization with double sampling, Baird 1995, thesis Section 3.2) with the settings of
# the thesis, Section 4.1: the same entries as dbrm_thesis.yml beside this file, less `loss` (DSBRM's objective, the
# product of two residuals mean δ'·δ'', has no Huber form that stays unbiased, and DSBRM takes no `loss`).
# Not the zoo's default for `--algo dsbrm` (that is dsbrm.yml, the class defaults): take it with
#   -conf "$(python -m sb3_dbrm.zoo hyperparams-path dsbrm_thesis)". The zoo command wraps each
# training env in sb3_dbrm.wrappers.DoubleSampleWrapper inside Monitor, so every transition carries a second next
# state s'' drawn from the same (s, a); on a deterministic env s'' = s' and DSBRM trains as DBRM does.
#
# From the thesis (see dbrm_thesis.yml for where each number comes from):
#   policy_kwargs 64-64 tanh (4.1.2), epsilon-greedy 0.1 -> 0.02 over the whole run (4.1.3), buffer 50 000,
#   batch 32, Adam 5e-4, gamma 0.99, learning starts at 1 000 samples (4.1.4)
# Our choices, as in dbrm_thesis.yml: one update per environment step, max_grad_norm 10, n_timesteps 100 000.
# The noisy ids are where double sampling matters: --env-kwargs noise_level:0.2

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
