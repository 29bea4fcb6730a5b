# Beyond the thesis, hypothesis H3 of the factor study: OpenAI Baselines deepq's Q-head and Q-learning.
# deepq's defaults (build_q_func(hiddens=[256], dueling=True)) put on the 64-64 tanh trunk a dueling head,
# each stream a 256-unit ReLU layer then a linear one, initialized as TF does (glorot-uniform weights, zero
# biases: sb3_dbrm.common.heads), and its Q-learning is Double DQN. Both arms get the head; the Q-learning
# arm is DoubleDQN. Everything else is the on-policy experiment's (onpolicy.yml), whose runs are the other arm.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/factors_deepq_head.yml --out results
name: factors_deepq_head
mode: online
n_timesteps: 60000
n_evals: 11
eval_episodes: 100
eval_epsilon: 0.02
eval_max_episode_steps: 1000
grid:
  algo: [double_dqn, dbrm]
  env: [Acrobot-v1, MountainCar-v0]
  noise_level: [0.0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  double_dqn:   # onpolicy.yml's dqn settings, with the head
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
    policy_kwargs: &deepq_head
      net_arch: [64, 64]
      activation_fn: tanh
      dueling: true
      head_net_arch: [256]
      head_activation_fn: relu
      head_init: glorot
  dbrm:   # the thesis's settings (filled by thesis_settings), with the head
    policy_kwargs: *deepq_head
