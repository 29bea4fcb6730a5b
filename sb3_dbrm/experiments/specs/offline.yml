# Thesis Section 4.3 (Figure 4.3): one dataset per (env, seed), the 1.875 million transitions DQN
# collects while it learns with epsilon-greedy exploration; then DQN and DBRM train on the same data
# with no environment interaction. n_timesteps counts gradient steps here.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/offline.yml --out results
name: offline
mode: offline
n_timesteps: 1875000
n_evals: 11
eval_episodes: 100
grid:
  algo: [dqn, dbrm]
  env: [CartPole-v1, Acrobot-v1, MountainCar-v0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dqn: &thesis_dqn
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
dataset:
  algo: dqn
  policy: learning       # record the learning agent's own transitions
  n_steps: 1875000
  hyperparams: *thesis_dqn
