# DBRM tuned per env with this project's Optuna search (beyond the thesis; the thesis profile is dbrm_thesis.yml).
# Each entry: dbrm_thesis.yml's entry with the best complete trial of the env's study over it, n_timesteps = rl-zoo3's
# tuned-DQN budget (the bar: CartPole-v1 500 at 50k, Acrobot-v1 -76.6 at 100k, MountainCar-v0 -100.8 at 120k).
# Made by, per env (two workers sharing one SQLite study; CartPole 4 trials each, Acrobot and MountainCar 3):
#   python -m sb3_dbrm.zoo train --algo dbrm --env ENV -n BUDGET -optimize --n-trials N --n-startup-trials 4 \
#       --n-evaluations 5 --eval-episodes 10 --sampler tpe --pruner median --no-optim-plots --num-threads 1 \
#       --storage sqlite:///dbrm-tuning.db --study-name dbrm-ENV --seed 100   # and --seed 101
#   python benchmarks/export_tuned.py --storage sqlite:///dbrm-tuning.db
# A small search (6 to 8 trials per env, mostly TPE's random start-up trials): a trial's value is one seed's
# final evaluation over 10 episodes, so these are promising settings, not optima; benchmarks/tuned.py measures
# them over 5 seeds beside rl-zoo3's tuned DQN (results in docs/zoo.md).

# study dbrm-CartPole-v1: trial 7 of 8 (5 complete, 3 pruned), final evaluation 500.0
CartPole-v1:
  n_timesteps: 50000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[64, 64], activation_fn=nn.Tanh)
  learning_rate: 0.00026942386605271004
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 16
  gamma: 0.99
  train_freq: 8
  gradient_steps: 8
  exploration_fraction: 0.06388780090469387
  exploration_initial_eps: 0.2639382020643356
  exploration_final_eps: 0.056223197534365194
  max_grad_norm: 10
  loss: squared
  residual_weight: 0.3917886955449487

# study dbrm-Acrobot-v1: trial 1 of 6 (5 complete, 1 pruned), final evaluation -82.5
Acrobot-v1:
  n_timesteps: 100000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[400, 300], activation_fn=nn.Tanh)
  learning_rate: 0.00015425836789242564
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 64
  gamma: 0.99
  train_freq: 9
  gradient_steps: 1
  exploration_fraction: 0.7354666686798894
  exploration_initial_eps: 0.23044200649455693
  exploration_final_eps: 0.11084551822495743
  max_grad_norm: 10
  loss: squared
  residual_weight: 0.2323536618147607

# study dbrm-MountainCar-v0: trial 2 of 6 (6 complete, 0 pruned), final evaluation -136.7
MountainCar-v0:
  n_timesteps: 120000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[64, 64], activation_fn=nn.Tanh)
  learning_rate: 0.0007374070290397033
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 16
  gamma: 0.99
  train_freq: 4
  gradient_steps: 2
  exploration_fraction: 0.21663993105521984
  exploration_initial_eps: 0.40419044397542697
  exploration_final_eps: 0.0011377014705146848
  max_grad_norm: 10
  loss: squared
  residual_weight: 0.6038045390428536
