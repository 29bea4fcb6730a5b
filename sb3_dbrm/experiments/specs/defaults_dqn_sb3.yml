# The defaults study's reference (docs/defaults.md): SB3's DQN at SB3's own defaults (stable-baselines3 2.x),
# every value written out, since the fleet fills the thesis's settings for keys a spec leaves out.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/defaults_dqn_sb3.yml --out results/defaults/runs
name: defaults_dqn_sb3
mode: online
n_timesteps:
  CartPole-v1: 50000
  Acrobot-v1: 100000
  MountainCar-v0: 120000
n_evals: 6
eval_episodes: 20
eval_epsilon: 0.0
eval_max_episode_steps: 1000
grid:
  algo: [dqn]
  env: [CartPole-v1, Acrobot-v1, MountainCar-v0]
  noise_level: [0.0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dqn:
    learning_rate: 1.0e-4
    buffer_size: 1000000
    learning_starts: 100
    batch_size: 32
    tau: 1.0
    gamma: 0.99
    train_freq: 4
    gradient_steps: 1
    target_update_interval: 10000
    exploration_fraction: 0.1
    exploration_initial_eps: 1.0
    exploration_final_eps: 0.05
    max_grad_norm: 10
    policy_kwargs: {net_arch: [64, 64], activation_fn: relu}
