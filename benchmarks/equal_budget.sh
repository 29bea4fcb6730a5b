#!/usr/bin/env bash
# The equal-budget study of docs/zoo.md: DBRM and DQN tuned on the fleet with the same search space where they share
# parameters, the same trials, seeds per trial and steps; the winners trained on the 20 held-out seeds (1000-1019)
# beside rl-zoo3's own tuned DQN; the report of both. Sizes from the environment (defaults: docs/zoo.md's full study):
#   ENVS="CartPole-v1:50000 Acrobot-v1:100000 MountainCar-v0:120000" TRIALS=40 STARTUP=10 SEEDS_PER_TRIAL=16
#   OUT=results/tuning STORAGE=sqlite:///tuning.db WORKERS=2
# e.g. CartPole alone, 10 trials of 8 seeds, one worker:
#   ENVS=CartPole-v1:50000 TRIALS=10 STARTUP=4 SEEDS_PER_TRIAL=8 WORKERS=1 OUT=results/tuning_cartpole \
#       STORAGE=sqlite:///tuning_cartpole.db bash benchmarks/equal_budget.sh
set -euo pipefail
ENVS=${ENVS:-"CartPole-v1:50000 Acrobot-v1:100000 MountainCar-v0:120000"}
TRIALS=${TRIALS:-40}
STARTUP=${STARTUP:-10}
SEEDS_PER_TRIAL=${SEEDS_PER_TRIAL:-16}
OUT=${OUT:-results/tuning}
STORAGE=${STORAGE:-sqlite:///tuning.db}
WORKERS=${WORKERS:-2}
PY=${PY:-python}
ZOO="$PY -m sb3_dbrm.zoo"

# the thesis's settings for both arms: the same unsampled hyperparameters (not dbrm.yml, DBRM's class defaults)
DQN_CONF="$($ZOO hyperparams-path dqn)"
DBRM_CONF="$($ZOO hyperparams-path dbrm_thesis)"
mkdir -p "$OUT"
names=()
for spec in $ENVS; do
  IFS=: read -r env steps <<< "$spec"
  for algo in dbrm dqn; do
    conf=(-conf "$DBRM_CONF")
    if [ "$algo" = dqn ]; then conf=(-conf "$DQN_CONF"); fi
    names+=("$algo-$env")
    for seed in $(seq 1 "$WORKERS"); do   # the workers share one study; the sampler's seed differs, the trials' seeds do not
      $ZOO train --algo "$algo" --env "$env" "${conf[@]}" -n "$steps" -optimize --engine fleet \
          --seeds-per-trial "$SEEDS_PER_TRIAL" --max-total-trials "$TRIALS" --n-startup-trials "$STARTUP" \
          --n-evaluations 5 --eval-episodes 20 --sampler tpe --pruner median --num-threads 1 --seed "$seed" \
          -f "$OUT/logs-$seed" --storage "$STORAGE" --study-name "$algo-$env" &
    done
    wait
  done
done
for algo in dbrm dqn; do   # every trial, the plots, and the winners over their entries
  studies=()
  for name in "${names[@]}"; do
    if [[ $name == "$algo-"* ]]; then studies+=("$name"); fi
  done
  $ZOO study-report --storage "$STORAGE" --study-name "${studies[@]}" -o "$OUT" --export "$OUT/${algo}_tuned.yml"
done
for spec in $ENVS; do   # seeds 1000-1019, 100 episodes each at the end (ε = 0.02)
  IFS=: read -r env steps <<< "$spec"
  $ZOO heldout --algo dbrm --env "$env" -conf "$OUT/dbrm_tuned.yml" --label tuned_dbrm --out "$OUT/heldout.csv"
  $ZOO heldout --algo dqn --env "$env" -conf "$OUT/dqn_tuned.yml" --label tuned_dqn --out "$OUT/heldout.csv"
  $ZOO heldout --algo dqn --env "$env" --label zoo_dqn --out "$OUT/heldout.csv"   # rl-zoo3's dqn.yml
done
$ZOO heldout-report "$OUT/heldout.csv" --compare tuned_dbrm tuned_dqn --out "$OUT/heldout.md"
