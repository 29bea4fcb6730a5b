# Thesis Section 4.2 (Figure 4.2): MountainCar made stochastic: with probability noise_level the
# environment executes a uniformly random action instead of the agent's (RandomActionWrapper).
# The thesis names 0.4 as an example level; the levels below are a grid around it.
# DSBRM (ours, not the thesis's) is the third arm: DBRM with double sampling, unbiased under the noise.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/mountaincar_noise.yml --out results
name: mountaincar_noise
mode: online
n_timesteps: 60000
n_evals: 11
eval_episodes: 100
grid:
  algo: [dqn, dbrm, dsbrm]
  env: [MountainCar-v0]
  noise_level: [0.0, 0.1, 0.2, 0.3, 0.4]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dqn:
    learning_rate: 5.0e-4
    buffer_size: 50000
    learning_starts: 1000
    batch_size: 32
    gamma: 0.99
    train_freq: 1
    gradient_steps: 1
    target_update_interval: 500
    exploration_fraction: 1.0
    exploration_initial_eps: 0.1
    exploration_final_eps: 0.02
    policy_kwargs: {net_arch: [64, 64], activation_fn: tanh}
  dbrm: {}
  dsbrm: {}  # the thesis's settings (thesis_settings fills every key a spec leaves out)
