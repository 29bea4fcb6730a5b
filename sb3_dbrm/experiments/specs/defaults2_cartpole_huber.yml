# The defaults study's stage 2 (docs/defaults.md): stage 1's winner 'dueling_explore' (batch 32, squared loss) and
# its variant with batch 128, both at the Huber loss (defaults2_cartpole.yml: at the squared loss),
# on CartPole-v1 at 50000 steps. DBRM throughout (residual weight 1).
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/defaults2_cartpole_huber.yml --out results/defaults2/runs
name: defaults2_cartpole_huber
mode: online
n_timesteps: 50000
n_evals: 6
eval_episodes: 20
eval_epsilon: 0.0
eval_max_episode_steps: 1000
grid:
  algo: [dbrm]
  env: [CartPole-v1]
  noise_level: [0.0]
  batch_size: [32, 128]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dbrm:
    learning_rate: 5.0e-4
    buffer_size: 50000
    learning_starts: 1000
    gamma: 0.99
    train_freq: 1
    gradient_steps: 1
    exploration_fraction: 0.1
    exploration_initial_eps: 1.0
    exploration_final_eps: 0.02
    max_grad_norm: 10
    residual_weight: 1.0
    loss: huber
    policy_kwargs: {net_arch: [64, 64], activation_fn: tanh, dueling: true, head_net_arch: [], head_init: glorot}
