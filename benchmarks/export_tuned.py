"""Write ``hyperparams/dbrm_tuned.yml`` from the best trial of each env's Optuna study (``train -optimize``).

    python benchmarks/export_tuned.py --storage sqlite:///dbrm-tuning.db [--envs CartPole-v1 Acrobot-v1 MountainCar-v0]
                                      [--study-prefix dbrm-] [--out sb3_dbrm/hyperparams/dbrm_tuned.yml]

Each entry is the env's entry of ``dbrm_thesis.yml`` (the thesis settings, which ``-optimize`` started from)
with the best complete trial's parameters over it (through the sampler's converter, as ``--trial-id``
would load them) and rl-zoo3's DQN budget as ``n_timesteps``. A comment above each entry records the
study, the trial and its value, and how many trials the study holds.
"""

import argparse
from pathlib import Path

import optuna
import yaml

from sb3_dbrm.zoo import hyperparams_path
from sb3_dbrm.zoo.samplers import ACTIVATION_FNS, convert_dbrm_params

# rl-zoo3's tuned DQN budgets (its benchmark's training steps), the bar the tuned profile is compared against
BUDGETS = {"CartPole-v1": 50_000, "Acrobot-v1": 100_000, "MountainCar-v0": 120_000}
ACTIVATION_NAMES = {cls: f"nn.{cls.__name__}" for cls in ACTIVATION_FNS.values()}


def tuned_entry(study: optuna.Study, base: dict, n_timesteps: int) -> tuple[dict, str]:
    """The thesis entry with the study's best complete trial over it, and a comment describing the trial."""
    complete = [trial for trial in study.trials if trial.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        raise SystemExit(f"study {study.study_name!r} has no complete trial")
    best = max(complete, key=lambda trial: trial.value)
    hyperparams = convert_dbrm_params(best.params)
    policy_kwargs = hyperparams.pop("policy_kwargs")
    entry = {**base, **hyperparams, "n_timesteps": n_timesteps}
    entry["policy_kwargs"] = (
        f"dict(net_arch={policy_kwargs['net_arch']}, activation_fn={ACTIVATION_NAMES[policy_kwargs['activation_fn']]})"
    )
    pruned = sum(trial.state == optuna.trial.TrialState.PRUNED for trial in study.trials)
    comment = (
        f"# study {study.study_name}: trial {best.number} of {len(study.trials)} ({len(complete)} complete, {pruned} pruned),"
        f" final evaluation {best.value:.1f}"
    )
    return entry, comment


def main(argv: list[str] | None = None) -> None:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--storage", required=True, help="the studies' Optuna storage (e.g. sqlite:///dbrm-tuning.db)")
    parser.add_argument("--envs", nargs="+", default=list(BUDGETS), choices=list(BUDGETS))
    parser.add_argument("--study-prefix", default="dbrm-")
    parser.add_argument("--out", type=Path, default=Path(hyperparams_path("dbrm_thesis")).with_name("dbrm_tuned.yml"))
    parser.add_argument("--header", default="", help="text for the file's opening comment (how the search was run)")
    args = parser.parse_args(argv)
    base = yaml.safe_load(Path(hyperparams_path("dbrm_thesis")).read_text())
    blocks = []
    for env_id in args.envs:
        study = optuna.load_study(study_name=f"{args.study_prefix}{env_id}", storage=args.storage)
        entry, comment = tuned_entry(study, base[env_id], BUDGETS[env_id])
        blocks.append(comment + "\n" + yaml.safe_dump({env_id: entry}, sort_keys=False))
    header = "".join(f"# {line}\n" if line else "#\n" for line in args.header.splitlines())
    text = header + "\n" + "\n".join(blocks)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(args.out)  # nothing half-written
    print(text)


if __name__ == "__main__":
    main()
