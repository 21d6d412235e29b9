import json

import numpy as np
import pytest
import torch

from experiments import case_study, plot_case_study


class KnownCritic(torch.nn.Module):
    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, s, a, h=None):
        return self.fn(s, a, h)


def test_value_curve_averages_both_ways_into_each_state_and_takes_the_min_critic():
    grid = np.linspace(0, 600, 7)
    q1 = KnownCritic(lambda s, a, h: s + 2 * a)        # (s'-1) + 2 = s'+1 and (s'+1) - 2 = s'-1: mean s'
    q2 = KnownCritic(lambda s, a, h: s + 2 * a + 5.0)  # always larger: the min picks q1
    raw, normalised = case_study.critic_value_curve(q1, q2, grid)
    np.testing.assert_allclose(raw, grid, atol=1e-4)
    np.testing.assert_allclose(normalised, grid / 600, atol=1e-6)


def test_value_curve_uses_the_given_hypothesis_and_min_max_normalises():
    grid = np.array([0.0, 100.0, 300.0])
    q = KnownCritic(lambda s, a, h: (s + a) ** 2 * h.sum(dim=1, keepdim=True))
    raw, normalised = case_study.critic_value_curve(q, q, grid, h=np.full(4, 0.5))
    np.testing.assert_allclose(raw, 2 * grid**2, rtol=1e-5)  # h sums to 2
    np.testing.assert_allclose(normalised, [0.0, 1 / 9, 1.0], atol=1e-6)


def test_tiny_case_study_records_and_plots_every_file(tmp_path):
    results = tmp_path / "results"
    argv = ["--total-timesteps", "600", "--learning-starts", "512", "--eval-frequency", "300",
            "--agents", "td3", "alh-a", "--results", str(results), "--jobs", "2"]
    case_study.main(argv)
    folders = sorted(p.name for p in results.iterdir())
    assert folders == ["alh-a__bias__seed1", "alh-a__non-bias__seed1", "td3__bias__seed1", "td3__non-bias__seed1"]
    for name in folders:
        folder = results / name
        for f in ["eval.csv", "eval_states.npz", "value_curve.npz", "done.json"]:
            assert (folder / f).is_file(), (name, f)
        with np.load(folder / "value_curve.npz") as v:
            assert v["grid"].shape == (601,) and v["normalised"].min() == 0 and v["normalised"].max() == 1
        states = np.load(folder / "eval_states.npz")
        assert sorted({k.split("_")[0] for k in states.files}) == ["step300", "step600"]
        assert len(states.files) == 20  # 10 episodes at each of 2 evaluations
        assert json.loads((folder / "done.json").read_text())["seed"] == 1
    # a repeated command runs nothing again
    stamp = (results / folders[0] / "done.json").stat().st_mtime_ns
    case_study.main(argv)
    assert (results / folders[0] / "done.json").stat().st_mtime_ns == stamp

    out = tmp_path / "figures"
    plot_case_study.main(["--results", str(results), "--out", str(out)])
    for f in ["state_distribution_non-bias.png", "state_distribution_bias.png", "value_curves.png",
              "eval_returns.png", "results.md"]:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    table = (out / "results.md").read_text()
    assert table.count("| non-bias |") == 2 and table.count("| bias |") == 2
    assert "return @ 600" in table and "near 480 @ 300" in table


def test_fraction_near_maximum():
    assert plot_case_study.fraction_near_maximum(np.array([450.0, 480.0, 510.0, 511.0, 0.0])) == pytest.approx(0.6)


def test_plotting_without_results_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no finished runs"):
        plot_case_study.main(["--results", str(tmp_path)])
