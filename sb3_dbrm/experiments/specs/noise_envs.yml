# The noise sweep of thesis Section 4.2 on the other two envs (ours: the thesis shows MountainCar only), where
# DBRM learns at noise 0 in the thesis: is its degradation the double-sampling bias? DSBRM (DBRM with a second,
# independent next state per transition) is the third arm. Settings and run lengths as the on-policy sweep.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/noise_envs.yml --out results
name: noise_envs
mode: online
n_timesteps: {CartPole-v1: 30000, Acrobot-v1: 60000}
n_evals: 11
eval_episodes: 100
grid:
  algo: [dqn, dbrm, dsbrm]
  env: [CartPole-v1, Acrobot-v1]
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
  dsbrm: {}
