"""experiments/mujoco/family_m30.py on hand-made sweep runs: the window mean of the last five evaluations, seeds pooled
from two folders (and a seed given twice refused), family M30 with the exact permutation p and Holm, ours beside the
authors' at 150k, and the power statement against its formula."""

import json
import math

import numpy as np
import pytest
from scipy import stats

from experiments.mujoco import family_m30

STEPS = [100_000, 125_000, 130_000, 135_000, 140_000, 145_000, 150_000]


def fake_run(results, variant, seed, values, **done):
    folder = results / f"HalfCheetah-v4__{variant}__seed{seed}"
    folder.mkdir(parents=True)
    rows = "".join(f"{step},{value},0\n" for step, value in zip(STEPS, values, strict=True))
    (folder / "eval.csv").write_text("step,mean,std\n" + rows)
    (folder / "done.json").write_text(json.dumps({"variant": variant, "seed": seed, **done}))


def test_the_window_mean_is_the_last_five_evaluations():
    steps = np.array(STEPS)
    returns = np.array([1000.0, 9999.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    assert family_m30.window_means({1: (steps, returns)}).tolist() == [3.0]
    with pytest.raises(SystemExit, match="no evaluation in 130000 to 150000"):
        family_m30.window_means({4: (steps[:2], returns[:2])})


def test_family_m30_pools_two_folders_and_corrects_over_the_three(tmp_path, capsys):
    old, new = tmp_path / "grid", tmp_path / "fresh"
    for seed, (alh, td3) in enumerate([(10, 1), (11, 2), (12, 3)], start=1):
        folder = old if seed == 1 else new
        fake_run(folder, "td3-alh-a", seed, [alh] * 7, wall_s=1234.4, provenance={"commit": "abcdef012345",
                                                                                     "clean": True})
        fake_run(folder, "td3-plain", seed, [td3] * 6 + [td3 + 5])  # 150k is 5 above the rest: window mean + 1
    family_m30.main(["--results", str(old), str(new), "--figure", str(tmp_path / "curves.png")])
    out = capsys.readouterr().out
    # M30-a alone has both arms: window means 10, 11, 12 against 2, 3, 4; every seed above: p = 2/20 exactly
    row = next(line for line in out.splitlines() if line.startswith("| M30-a"))
    assert row.startswith("| M30-a | ALH-a (3) | TD3 (3) | a hypothesis from M, or none | +8.0 [")
    assert row.endswith("| 0.1 | 0.1 |") and "1 of the 3 comparisons of family M30" in out
    # the authors' ten seeds at 150k beside ours: Welch's interval and p
    from experiments.shared.authors_runs import mujoco_runs
    from experiments.shared.stats import values_at

    theirs = values_at(mujoco_runs()["HalfCheetah-v3"]["td3-alh-a"], 150_000)
    ours = np.array([10.0, 11.0, 12.0])
    p = stats.ttest_ind(ours, theirs, equal_var=False).pvalue
    assert f"| ALH-a | 11.0 (3) | {theirs.mean():.1f} (10) | {11 - theirs.mean():+.1f} [" in out
    assert f"| {p:.3g} |" in out
    assert "| TD3 | 3 | 2.0 ± 1.0 | 7.0 ± 1.0 | 3.0 ± 1.0 |" in out
    # every run's row, with its wall time and revision where done.json has them, and where the runs came from
    assert "| ALH-a | 2 | 11.0 | 11.0 | 11.0 | 1234 | abcdef0 |" in out
    assert "| TD3 | 3 | 3.0 | 8.0 | 4.0 | – | – |" in out
    assert "| ALH-a | 3 | abcdef0 |" in out
    assert (tmp_path / "curves.png").stat().st_size > 10_000


def test_a_seed_in_two_folders_is_refused(tmp_path):
    for folder in ("a", "b"):
        fake_run(tmp_path / folder, "td3-plain", 1, [1] * 7)
    with pytest.raises(SystemExit, match="td3-plain seed 1 is in two of the folders given"):
        family_m30.main(["--results", str(tmp_path / "a"), str(tmp_path / "b")])
    with pytest.raises(SystemExit):
        family_m30.main(["--results", str(tmp_path / "missing")])


def test_the_power_statement_is_its_formula_on_the_spreads_given(tmp_path, capsys):
    for seed, (alh, td3) in enumerate([(10, 1), (14, 2), (12, 6)], start=1):
        fake_run(tmp_path, "td3-alh-a", seed, [alh] * 7)
        fake_run(tmp_path, "td3-plain", seed, [td3] * 7)
    family_m30.main(["--power", "--results", str(tmp_path)])
    out = capsys.readouterr().out
    sx, sy = np.std([10, 14, 12], ddof=1), np.std([1, 2, 6], ddof=1)
    se = math.sqrt((sx**2 + sy**2) / 30)
    at = [(stats.t.ppf(1 - a / 2, 58) + stats.t.ppf(0.8, 58)) * se for a in (0.05 / 3, 0.05)]
    assert f"| M30-a | {sx:.0f} (3) | {sy:.0f} (3) | {at[0]:.0f} | {at[1]:.0f} |" in out
    # the formula's power, checked by simulation: a true difference of at[0] is found about 80% of the time
    rng = np.random.default_rng(0)
    x = rng.normal(at[0], sx, (4000, 30))
    y = rng.normal(0, sy, (4000, 30))
    found = stats.ttest_ind(x, y, axis=1, equal_var=False).pvalue < 0.05 / 3
    assert 0.77 < found.mean() < 0.83
