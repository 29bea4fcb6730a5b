# dbrm tuned on the fleet engine (python -m sb3_dbrm.zoo train -optimize --engine fleet): each entry
# is the entry the study started from with its best complete trial over it, n_timesteps the study's steps.
# A trial trained one fleet of seeds (10000 + S t + j for trial t, S seeds per trial; no
# trial used the held-out seeds 1000-1019) and was scored by the IQM of its seeds' final
# evaluations (20 episodes each, ε = 0.02). Train it with: -conf <this file>.

# study dbrm-Acrobot-v1: trial 0 of 4 (4 complete, 0 pruned), IQM of its 16 seeds' final returns -86.31
#   storage: sqlite:///tuning_acrobot.db
#   command: python -m sb3_dbrm.zoo train --algo dbrm --env Acrobot-v1 -conf sb3_dbrm/hyperparams/dbrm_thesis.yml -n 100000 -optimize --engine fleet --seeds-per-trial 16 --max-total-trials 4 --n-startup-trials 4 --n-evaluations 5 --eval-episodes 20 --sampler tpe --pruner median --num-threads 1 --seed 1 -f results/tuning_acrobot/logs-1 --storage sqlite:///tuning_acrobot.db --study-name dbrm-Acrobot-v1
Acrobot-v1:
  n_timesteps: 100000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[256, 256], activation_fn=nn.ReLU)
  learning_rate: 9.111295702454761e-05
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 128
  gamma: 0.99
  train_freq: 4
  gradient_steps: 1
  exploration_fraction: 0.4269291005191364
  exploration_initial_eps: 0.5618758973031891
  exploration_final_eps: 0.08383890288065897
  max_grad_norm: 10
  loss: squared
  residual_weight: 0.6704675101784022
