# dbrm tuned on the fleet engine (python -m sb3_dbrm.zoo train -optimize --engine fleet): each entry
# is the entry the study started from with its best complete trial over it, n_timesteps the study's steps.
# A trial trained one fleet of seeds (10000 + S t + j for trial t, S seeds per trial; no
# trial used the held-out seeds 1000-1019) and was scored by the IQM of its seeds' final
# evaluations (10 episodes each, ε = 0.02). Train it with: -conf <this file>.

# study dbrm-CartPole-v1-demo: trial 3 of 4 (4 complete, 0 pruned), IQM of its 8 seeds' final returns 135.1
#   storage: sqlite:///tuning_demo.db
#   command: python -m sb3_dbrm.zoo train --algo dbrm --env CartPole-v1 -optimize --engine fleet --seeds-per-trial 8 --n-trials 4 -n 5000 --n-evaluations 5 --eval-episodes 10 --n-startup-trials 2 --sampler tpe --pruner median --seed 0 --num-threads 1 --storage sqlite:///tuning_demo.db --study-name dbrm-CartPole-v1-demo
CartPole-v1:
  n_timesteps: 5000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[400, 300], activation_fn=nn.Tanh)
  learning_rate: 0.0014435834223029322
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 16
  gamma: 0.99
  train_freq: 9
  gradient_steps: 9
  exploration_fraction: 0.21209555728876128
  exploration_initial_eps: 0.9850669405224781
  exploration_final_eps: 0.03862413461064873
  max_grad_norm: 10
  loss: squared
  residual_weight: 0.27903579896303987
