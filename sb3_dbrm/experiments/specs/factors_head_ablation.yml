# Beyond the thesis: which piece of Baselines deepq's Q-head (factors_deepq_head.yml) rescues DBRM on Acrobot-v1.
# Each variant removes or changes one piece of the full head (dueling, a 256-unit ReLU layer per stream, glorot
# init), on the thesis settings' 64-64 tanh trunk; the full head itself is factors_deepq_head.yml's DBRM arm.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/factors_head_ablation.yml --out results
name: factors_head_ablation
mode: online
n_timesteps: 60000
n_evals: 11
eval_episodes: 100
eval_epsilon: 0.02
eval_max_episode_steps: 1000
grid:
  algo: [dbrm]
  env: [Acrobot-v1]
  noise_level: [0.0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  policy_kwargs:
    # the dueling split alone: V + A - mean A, each stream one linear layer on the trunk
    - {net_arch: [64, 64], activation_fn: tanh, dueling: true, head_net_arch: [], head_init: glorot}
    # the 256-unit ReLU layer alone, no dueling split
    - {net_arch: [64, 64], activation_fn: tanh, dueling: false, head_net_arch: [256], head_activation_fn: relu, head_init: glorot}
    # the full head with PyTorch's default initialization instead of glorot / zero biases
    - {net_arch: [64, 64], activation_fn: tanh, dueling: true, head_net_arch: [256], head_activation_fn: relu, head_init: torch}
    # the full head with tanh in place of its ReLU
    - {net_arch: [64, 64], activation_fn: tanh, dueling: true, head_net_arch: [256], head_activation_fn: tanh, head_init: glorot}
    # no head at all, only the output layer initialized as TF does (glorot-uniform weights, zero biases): both
    # variants above that rescue DBRM keep glorot init, so this separates the initialization from the architecture
    - {net_arch: [64, 64], activation_fn: tanh, dueling: false, head_net_arch: [], head_init: glorot}
hyperparams:
  dbrm: {}
