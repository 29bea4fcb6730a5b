"""What the report's sections share: a run's key and its final rows, across sweeps whose run ids coincide."""

from pathlib import Path

import pandas as pd

from sb3_dbrm.reports import factors, thesis
from sb3_dbrm.reports.sections import RUN_KEY, final_rows

REPOSITORY = Path(__file__).resolve().parents[1]


def _runs(sweep: str, timesteps: int, final: float) -> pd.DataFrame:
    # the same run ids in every sweep, as the grid makes them: algo, env, noise level, seed
    rows = [
        dict(
            sweep=sweep,
            run_id=f"{algo}_CartPole-v1_noise0.0_seed{seed}",
            algo=algo,
            env="CartPole-v1",
            seed=seed,
            timestep=timestep,
            mc_return=final * timestep / timesteps,
        )
        for algo in ("dqn", "dbrm")
        for seed in range(3)
        for timestep in range(0, timesteps + 1, timesteps // 10)
    ]
    return pd.DataFrame(rows)


def test_final_rows_keeps_each_sweeps_run_where_ids_collide():
    # the on-policy runs end at 30k steps, the offline runs of the same ids at 60k gradient steps
    frame = pd.concat([_runs("onpolicy", 30_000, 200.0), _runs("offline", 60_000, 100.0)], ignore_index=True)
    assert frame.groupby("run_id")["sweep"].nunique().eq(2).all()  # every id names a run of both sweeps
    finals = final_rows(frame)
    assert len(finals) == 12 and not finals.duplicated(list(RUN_KEY)).any()
    by_sweep = finals.groupby("sweep")
    assert by_sweep["timestep"].unique().to_dict() == {"offline": [60_000], "onpolicy": [30_000]}
    assert by_sweep["mc_return"].mean().to_dict() == {"offline": 100.0, "onpolicy": 200.0}
    # the names the reports import it by
    assert thesis.final_rows is final_rows and factors.final_rows is final_rows


def test_final_rows_of_one_sweep_without_a_sweep_column():
    frame = _runs("onpolicy", 30_000, 200.0).drop(columns="sweep")
    assert len(final_rows(frame)) == 6 and set(final_rows(frame)["timestep"]) == {30_000}


def test_final_rows_of_the_shipped_quick_results_has_every_sweeps_runs():
    results = pd.read_csv(REPOSITORY / "results" / "quick" / "results.csv")
    finals = final_rows(results)
    assert len(finals) == len(results[list(RUN_KEY)].drop_duplicates())
    cartpole = finals[(finals["sweep"] == "onpolicy") & (finals["env"] == "CartPole-v1")]
    assert sorted(cartpole["algo"]) == ["dbrm"] * 3 + ["dqn"] * 3 and set(cartpole["timestep"]) == {30_000}


def test_report_modules_do_not_import_each_other():
    for name in ("thesis", "factors"):
        source = (REPOSITORY / "sb3_dbrm" / "reports" / f"{name}.py").read_text()
        other = {"thesis": "factors", "factors": "thesis"}[name]
        assert f"sb3_dbrm.reports.{other}" not in source and f"from sb3_dbrm.reports import {other}" not in source


def test_the_value_error_claim_compares_q0_with_mc0_on_every_env():
    import numpy as np
    import pandas as pd

    from sb3_dbrm.reports.claims import NOT_REPRODUCED, REPRODUCED, decide
    from sb3_dbrm.reports.thesis import value_error_claim

    rng = np.random.default_rng(0)

    def frame(q_error: float, dbrm_error: float) -> pd.DataFrame:
        rows = [
            dict(
                run_id=f"{algo}_{env}_{seed}",
                algo=algo,
                env=env,
                seed=seed,
                timestep=100,
                mc_return=0.0,
                mc0=-50.0,
                q0=-50.0 + error * (1 + 0.05 * rng.standard_normal()),
            )
            for env in ("CartPole-v1", "Acrobot-v1")
            for algo, error in (("dqn", q_error), ("dbrm", dbrm_error))
            for seed in range(10)
        ]
        return pd.DataFrame(rows)

    (further,) = decide([value_error_claim(frame(40.0, 5.0), "dqn", "DQN")])
    assert further.verdict == REPRODUCED and [part.claim for part in further.parts] == [
        "CartPole-v1: Q-learning's |q0 - mc0| above DBRM's",
        "Acrobot-v1: Q-learning's |q0 - mc0| above DBRM's",
    ]
    (closer,) = decide([value_error_claim(frame(5.0, 40.0), "dqn", "DQN")])
    assert closer.verdict == NOT_REPRODUCED
