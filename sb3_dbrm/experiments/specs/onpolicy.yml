# Thesis Section 4.1 (Figure 4.1): "on-policy" DQN and DBRM, each collecting its own data.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/onpolicy.yml --out results
name: onpolicy
mode: online
# The thesis evaluates "around every 3000 training steps (or 6000 steps, depending on the total
# duration)", 11 times: 30 000 or 60 000 steps. It does not say which environment had which.
n_timesteps:
  CartPole-v1: 30000
  Acrobot-v1: 60000
  MountainCar-v0: 60000
n_evals: 11
eval_episodes: 100
eval_epsilon: 0.02
eval_max_episode_steps: 1000   # on top of the envs' own limits (500, 500, 200), as with 2019 gym
grid:
  algo: [dqn, dbrm]
  env: [CartPole-v1, Acrobot-v1, MountainCar-v0]
  noise_level: [0.0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]   # "averaged over 10 runs"
hyperparams:
  # Section 4.1.2-4.1.4: MLP 64-64 tanh, Adam 5e-4, batch 32, buffer 50 000, gamma 0.99, learning after
  # 1 000 samples, epsilon 0.1 -> 0.02 linearly over training; DQN: Huber loss (SB3's), target network
  # updated every 500 steps.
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
  dbrm: {}   # the thesis's settings: a spec's DBRM runs are built on THESIS_HYPERPARAMS (sb3_dbrm.common.thesis), not on the class defaults
