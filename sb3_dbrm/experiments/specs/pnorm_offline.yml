# Thesis Section 4.3.2 and Appendix B.1 (Figure B.1): p-norm DBRM trained off-policy on an
# "exploration buffer": DQN learns for 1.875 million steps, then its final greedy policy acts with
# a 0.6 chance of a random action for 2.5 million transitions. p = 2 is DBRM itself.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/pnorm_offline.yml --out results
name: pnorm_offline
mode: offline
n_timesteps: 2500000
n_evals: 11
eval_episodes: 100
grid:
  algo: [pnorm_dbrm]
  env: [CartPole-v1, Acrobot-v1, MountainCar-v0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  p: [2, 6, 10]
hyperparams:
  pnorm_dbrm: {}
dataset:
  algo: dqn
  policy: trained
  train_timesteps: 1875000
  random_action_prob: 0.6
  n_steps: 2500000
  hyperparams:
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
