# The defaults study's stage 2b (docs/defaults.md): PNormDBRM (p = 10) at 'de_batch128', DBRM's new defaults (the defaults study's winner).
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/defaults2_pnorm_de_batch128.yml --out results/defaults2/runs
name: defaults2_pnorm_de_batch128
mode: online
n_timesteps:
  CartPole-v1: 50000
  Acrobot-v1: 100000
n_evals: 6
eval_episodes: 20
eval_epsilon: 0.0
eval_max_episode_steps: 1000
grid:
  algo: [pnorm_dbrm]
  env: [CartPole-v1, Acrobot-v1]
  noise_level: [0.0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
hyperparams:
  pnorm_dbrm:
    p: 10
    learning_rate: 5.0e-4
    buffer_size: 50000
    learning_starts: 1000
    batch_size: 128
    gamma: 0.99
    train_freq: 1
    gradient_steps: 1
    exploration_fraction: 0.1
    exploration_initial_eps: 1.0
    exploration_final_eps: 0.02
    max_grad_norm: 10
    residual_weight: 1.0
    policy_kwargs: {net_arch: [64, 64], activation_fn: tanh, dueling: true, head_net_arch: [], head_init: glorot}
