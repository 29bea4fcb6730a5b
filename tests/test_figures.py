"""The report's figures say what a reviewer needs: legends in order, what ran, whole ranges, every seed, scales apart."""

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm.reports import figures, pnorm, thesis


def _runs(ps=(10.0, 2.0, 6.0), seeds: int = 3, steps=(0, 1000, 2000), env: str = "Acrobot-v1") -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for p in ps:
        for seed in range(seeds):
            for step in steps:
                rows.append(
                    dict(
                        sweep="pnorm_offline",
                        run_id=f"{env}_p{p}_seed{seed}",
                        env=env,
                        algo="pnorm_dbrm",
                        p=p,
                        seed=seed,
                        timestep=step,
                        mc_return=-500.0 + 400 * (seed % 2) * step / steps[-1],  # seeds split: learners and not
                        loss=(10.0**p) * (2.0 - step / steps[-1]) if step else np.nan,  # each p its own scale
                        bellman_residual=rng.uniform(0.1, 0.2),
                    )
                )
    return pd.DataFrame(rows)


@pytest.fixture
def drawn(monkeypatch):
    kept, close = [], figures.plt.close
    monkeypatch.setattr(figures.plt, "close", kept.append)  # keep the figure to look at it
    yield kept
    for figure in list(kept):
        close(figure)


def test_hue_order_and_labels():
    assert figures.hue_order([10.0, 2.0, 6.0]) == [2.0, 6.0, 10.0]
    assert figures.hue_order(["dqn", "dbrm"]) == ["dbrm", "dqn"]
    assert [figures.hue_label("p", p) for p in (2.0, 10)] == ["p=2", "p=10"]
    assert figures.hue_label("algo", "dbrm") == "dbrm"


def test_the_pnorm_figure_reads_as_it_should(tmp_path, drawn):
    frame = _runs()
    rows = (("mc_return", "MC return"), ("loss", "training loss"), ("bellman_residual", "L_D(f; f)"))
    figures.learning_figure(frame, tmp_path / "f.png", hue="p", envs=["Acrobot-v1"], rows=rows, normalized_rows=("loss",))
    (figure,) = drawn
    returns, loss, _ = (row[0] for row in np.asarray(figure.axes).reshape(3, 1))
    # the legend in numeric order
    assert [text.get_text() for text in returns.get_legend().get_texts()] == ["p=2", "p=6", "p=10"]
    # the whole range of Acrobot's returns, whatever the data
    low, high = returns.get_ylim()
    assert low <= -500 and high >= 0 and high - low <= 1.1 * 500
    # every seed faint under each mean: 3 seeds + 1 mean per p
    assert len(returns.get_lines()) == 3 * (3 + 1)
    # each p's own objective over its first value: every mean starts at 1, though p = 10's loss is 10^8 times p = 2's
    means = [line for line in loss.get_lines() if line.get_linewidth() > 1]
    assert [line.get_ydata()[0] for line in means] == pytest.approx([1.0, 1.0, 1.0])
    assert loss.get_ylabel() == "training loss / its first value"


def test_returns_beyond_the_range_widen_the_axis_and_say_so(tmp_path, drawn):
    frame = _runs(ps=(2.0,)).assign(mc_return=lambda f: f["mc_return"] - 100)
    figures.learning_figure(frame, tmp_path / "f.png", hue="p", envs=["Acrobot-v1"], rows=(("mc_return", "MC return"),))
    (axis,) = drawn[0].axes
    assert axis.get_ylim()[0] <= -600 and any("beyond the env's range" in text.get_text() for text in axis.texts)


def test_what_ran_comes_from_the_data():
    frame = pd.concat([_runs(ps=(2.0,), steps=(0, 30_000)), _runs(ps=(2.0,), steps=(0, 60_000), env="MountainCar-v0")])
    assert (
        thesis.what_ran(frame) == "3 seeds per line (faint: each); 30 000 steps on Acrobot-v1; 60 000 steps on MountainCar-v0"
    )
    assert thesis.what_ran(_runs(steps=(0, 2_500_000)), "gradient steps") == (
        "3 seeds per line (faint: each); 2 500 000 gradient steps"
    )


def test_the_pnorm_section_titles_its_figure_with_the_length_that_ran(tmp_path, drawn):
    pnorm.pnorm_section(_runs(steps=(0, 1_000_000, 2_500_000)), tmp_path)
    title = drawn[0]._suptitle.get_text()
    assert "2 500 000 gradient steps" in title and "Fig. B.1's length" in title and "10 000 000" in title
    drawn.clear()
    pnorm.pnorm_section(_runs(steps=(0, 30_000, 60_000)), tmp_path)
    title = drawn[0]._suptitle.get_text()
    assert "60 000 gradient steps" in title and "Fig. B.1: 2 500 000" in title
