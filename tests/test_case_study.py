import importlib
import json
import math
import shutil

import numpy as np
import pytest
import torch

from cleanrl_alh.plumbing.evaluation import value_reader
from envs import value_curve
from experiments import compare_reruns
from experiments.case_study import figures as case_study_figures
from experiments.case_study import plot as plot_case_study
from experiments.case_study import report as case_study_report
from experiments.case_study import run as case_study
from experiments.case_study import runs as case_study_runs
from experiments.shared import figures, runner, stats
from experiments.shared import runs as runs_module
from tests.conftest import episode_states

FILES_WRITTEN = ["authors_curves.png", "eval_returns.png", "results.md", "state_distribution_bias.png",
                 "state_distribution_non-bias.png", "value_curves.png"]


class KnownCritic(torch.nn.Module):
    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, s, a, h=None):
        return self.fn(s, a, h)


def test_value_curve_averages_both_ways_into_each_state_and_takes_the_min_critic(td3):
    grid = np.linspace(0, 600, 7)
    q1 = KnownCritic(lambda s, a, h: s + 2 * a)        # (s'-1) + 2 = s'+1 and (s'+1) - 2 = s'-1: mean s'
    q2 = KnownCritic(lambda s, a, h: s + 2 * a + 5.0)  # always larger: the min picks q1
    raw, normalised = value_curve(value_reader([q1, q2], None, "cpu"), grid)
    np.testing.assert_allclose(raw, grid, atol=1e-4)
    np.testing.assert_allclose(normalised, grid / 600, atol=1e-6)


def test_value_curve_uses_the_given_hypothesis_and_min_max_normalises(td3):
    grid = np.array([0.0, 100.0, 300.0])
    q = KnownCritic(lambda s, a, h: (s + a) ** 2 * h.sum(dim=1, keepdim=True))
    raw, normalised = value_curve(value_reader([q, q], torch.full((4,), 0.5), "cpu"), grid)
    np.testing.assert_allclose(raw, 2 * grid**2, rtol=1e-5)  # h sums to 2
    np.testing.assert_allclose(normalised, [0.0, 1 / 9, 1.0], atol=1e-6)


def test_tiny_case_study_records_and_plots_every_file(tmp_path):
    results = tmp_path / "results"
    argv = ["--seeds", "1", "--total-timesteps", "600", "--learning-starts", "512", "--eval-frequency", "300",
            "--agents", "td3", "alh-a", "--results", str(results), "--jobs", "2", "--checkpoint-frequency", "600"]
    case_study.main(argv)
    folders = sorted(p.name for p in results.iterdir() if p.is_dir())  # not the runs' .lock files
    assert folders == ["alh-a__bias__seed1", "alh-a__non-bias__seed1", "td3__bias__seed1", "td3__non-bias__seed1"]
    for name in folders:
        folder = results / name
        for f in ["eval.csv", "eval_states.npz", "value_curve.npz", "value_curves.npz", "done.json"]:
            assert (folder / f).is_file(), (name, f)
        with np.load(folder / "value_curve.npz") as v, np.load(folder / "value_curves.npz") as every:
            assert v["grid"].shape == (601,) and v["normalised"].min() == 0 and v["normalised"].max() == 1
            # the curve of the last evaluation is the end-of-training curve of the saved model
            assert every["steps"].tolist() == [300, 600] and every["raw"].shape == (2, 601)
            np.testing.assert_allclose(every["raw"][-1], v["raw"], rtol=1e-6)
        states = episode_states(np.load(folder / "eval_states.npz"))
        assert sorted({k.split("_")[0] for k in states}) == ["step300", "step600"]
        assert len(states) == 20  # 10 episodes at each of 2 evaluations
        assert json.loads((folder / "done.json").read_text())["seed"] == 1
        # what the hypothesis carries, for the agent that has one, from its last checkpoint's replay buffer
        assert (folder / "hypothesis_measures.json").is_file() == name.startswith("alh")
        if name.startswith("alh"):
            measures = json.loads((folder / "hypothesis_measures.json").read_text())
            assert measures["replay_step"] == measures["model_step"] == 600
            assert 0 <= measures["saturated_share"] <= 1 and 0 < measures["embedding_mean_norm"] <= 1 + 1e-9
    # a repeated command runs nothing again
    stamp = (results / folders[0] / "done.json").stat().st_mtime_ns
    case_study.main(argv)
    assert (results / folders[0] / "done.json").stat().st_mtime_ns == stamp

    out = tmp_path / "figures"
    plot_case_study.main(["--results", str(results), "--out", str(out)])
    # runs of this code save their evaluation actions: the action figure is drawn too
    assert sorted(p.name for p in out.iterdir()) == sorted([*FILES_WRITTEN, "actions_non-bias.png"])
    table = (out / "results.md").read_text()
    # one row in each of our 7 tables, and the authors' rates beside ours
    assert table.count("| non-bias | TD3 | ") == 8 and table.count("| bias | ALH-a | ") == 8
    assert json.loads((results / folders[0] / "done.json").read_text())["provenance"]["cpu"]
    assert table.count("| non-bias | TD3 (authors) |") == 1  # the arrival row; they have no step 300 or 600
    assert "return @ 600" in table and "near 480 @ 300" in table and "peak @ 600" in table
    plot_case_study.main(["--results", str(results), "--out", str(tmp_path / "plain"), "--no-authors"])
    assert "(authors)" not in (tmp_path / "plain" / "results.md").read_text()
    assert not (tmp_path / "plain" / "authors_curves.png").exists()

    # two results folders make the one report of their runs together; a run in both is refused
    split = tmp_path / "split"
    for name in folders:
        shutil.copytree(results / name, split / name.split("__")[0] / name)
    merged = tmp_path / "merged"
    plot_case_study.main(["--results", str(split / "td3"), str(split / "alh-a"), "--out", str(merged), "--no-authors"])
    assert (merged / "results.md").read_text() == (tmp_path / "plain" / "results.md").read_text()
    plot_case_study.main(["--results", str(results), "--out", str(merged), "--no-authors", "--seeds", "1"])
    assert (merged / "results.md").read_text() == (tmp_path / "plain" / "results.md").read_text()
    with pytest.raises(SystemExit, match="no finished run has a seed from 1 to 0"):
        plot_case_study.main(["--results", str(results), "--out", str(merged), "--seeds", "0"])
    with pytest.raises(SystemExit, match="TD3|td3"):
        plot_case_study.main(["--results", str(split / "td3"), str(results), "--out", str(merged)])


def test_reuse_copies_only_runs_finished_with_the_same_config_and_ignores_output_only_flags(tmp_path):
    old_argv = ["--seed", "1", "--total-timesteps", "600"]
    new_jobs = case_study.jobs(["td3", "alh-a"], ["non-bias"], [1], 600, 512, 300, tmp_path / "new")
    source = tmp_path / "old"
    for folder, _, config in new_jobs:
        # as a grid from before --save-value-curves wrote it: the same run without the output-only flag
        old_config = {**config, "argv": [a for a in config["argv"] if a != "--save-value-curves"]}
        (source / folder.name / "runs").mkdir(parents=True)
        (source / folder.name / "eval.csv").write_text("step,mean\n")
        runner.mark_done(source / folder.name, old_config, wall_s=12.0)
    other = {**new_jobs[1][2], "argv": old_argv}  # same folder name, another run: not reused
    runner.mark_done(source / new_jobs[1][0].name, other)
    assert case_study.reuse_finished(new_jobs, [source]) == 1
    reused = new_jobs[0][0]
    assert runner.is_done(reused, new_jobs[0][2]) and (reused / "eval.csv").is_file()
    assert not (reused / "runs").exists()  # checkpoints stay behind
    assert not new_jobs[1][0].exists()


def test_near_480_is_the_band_of_the_authors_histogram_bins_within_30_of_480():
    edges = np.linspace(-10, 610, 100)  # their 99 bins; bins 73 to 82 have centres in [450, 510]
    assert case_study_runs.NEAR_BAND == pytest.approx((edges[73], edges[83]))
    assert case_study_runs.NEAR_BAND == pytest.approx((447.1717, 509.7980), abs=1e-4)
    states = np.array([447.2, 480.0, 509.7, 509.8, 447.1, 0.0])
    assert case_study_runs.fraction_near_maximum(states) == pytest.approx(0.5)
    assert case_study_runs.fraction_near_maximum(states, band=(440.0, 520.0)) == pytest.approx(5 / 6)


def at_480(near, total=10):
    """``total`` states of which ``near`` sit at the global maximum and the rest at the local one, 240."""
    return np.array([480.0] * near + [240.0] * (total - near))


def near(states_by_step):
    return {step: case_study_runs.fraction_near_maximum(x) for step, x in states_by_step.items()}


def test_arrival_is_the_first_step_whose_fraction_reaches_the_threshold():
    states = {300: at_480(9), 100: at_480(4), 200: at_480(6), 400: at_480(0)}  # order of the keys does not matter
    assert case_study_runs.arrival_step(near(states)) == 200
    assert case_study_runs.arrival_step(near(states), threshold=0.9) == 300
    assert case_study_runs.arrival_step(near(states), threshold=0.95) is None


def test_arrival_counts_exactly_half_and_never_arrives_below_it():
    assert case_study_runs.arrival_step(near({100: at_480(4), 200: at_480(5), 300: at_480(10)})) == 200
    assert case_study_runs.arrival_step(near({100: at_480(49, 100), 200: at_480(2, 5)})) is None
    assert case_study_runs.arrival_step(near({100: np.array([447.0, 510.0])})) is None  # outside the band


@pytest.mark.parametrize(("successes", "n", "low", "high"), [
    (0, 10, 0.0, 0.27753),    # centre = (z^2/20) / (1 + z^2/10) = half-width
    (3, 10, 0.10779, 0.60322),
    (5, 10, 0.23659, 0.76341),
    (10, 10, 0.72247, 1.0),
    (1, 1, 0.20655, 1.0),
    (9, 30, 0.16665, 0.47876),  # the 30-seed grid's ALH-g, [0.17, 0.48] in docs/case_study.md
])
def test_wilson_interval_matches_hand_computed_values(successes, n, low, high):
    # the interval without continuity correction (scipy's "wilson"; its "wilsoncc" gives [0.081, 0.646] for 3 of 10)
    assert stats.wilson_interval(successes, n) == pytest.approx((low, high), abs=1e-5)


def test_wilson_interval_rejects_impossible_counts():
    for successes, n in [(0, 0), (3, 2), (-1, 5)]:
        with pytest.raises(ValueError):
            stats.wilson_interval(successes, n)


@pytest.mark.parametrize("counts, p", [
    ((4, 10, 0, 10), 210 / 4845),   # all 4 arrivals in A: C(10,4) / C(20,4)
    ((2, 5, 0, 5), 10 / 45),        # C(5,2) / C(10,2)
    ((3, 5, 1, 5), (4 * 15 + 6) / 252),  # A gets 3 or 4: (C(4,3)C(6,2) + C(4,4)C(6,1)) / C(10,5)
    ((0, 10, 0, 10), 1.0),           # no arrivals anywhere: nothing to tell
    ((0, 10, 5, 10), 1.0),           # A arriving at least 0 times is certain
    # the 30-seed grid (docs/case_study.md: p 0.001 and 0.005): all 9 or 7 arrivals in A's 30 of the 60 seeds
    ((9, 30, 0, 30), math.comb(30, 9) / math.comb(60, 9)),
    ((7, 30, 0, 30), math.comb(30, 7) / math.comb(60, 7)),
])
def test_fisher_one_sided_matches_hand_computed_tails(counts, p):
    assert stats.fisher_one_sided(*counts) == pytest.approx(p, abs=1e-12)


@pytest.mark.parametrize("counts, p", [
    # pooled 3 of 20, A has 10: P(k) = C(3,k) C(17,10-k) / C(20,10) = 0.105, 0.395, 0.395, 0.105 for k = 0..3;
    # the observed k = 3 and the equally likely k = 0 are the splits no more likely than it
    ((3, 10, 0, 10), 2 * 19448 / 184756),
    ((0, 10, 3, 10), 2 * 19448 / 184756),  # symmetric
    ((1, 10, 2, 10), 1.0),                 # every split is at most as likely as the most likely one
    ((0, 10, 0, 10), 1.0),
    # pooled 5 of 15, A has 5: P(k) = C(5,k) C(10,5-k) / C(15,5) = (252, 1050, 1200, 450, 50, 1) / 3003;
    # observed k = 4: the splits k = 4 and k = 5 are no more likely
    ((4, 5, 1, 10), (50 + 1) / 3003),
    ((5, 5, 0, 10), 1 / 3003),
])
def test_fisher_two_sided_matches_hand_computed_sums(counts, p):
    assert stats.fisher_two_sided(*counts) == pytest.approx(p, abs=1e-12)


def test_fisher_one_sided_rejects_impossible_counts():
    for counts in [(1, 0, 0, 5), (3, 2, 0, 5), (0, 5, 6, 5)]:
        with pytest.raises(ValueError):
            stats.fisher_one_sided(*counts)


def test_summary_steps_follow_the_budget_of_the_data():
    assert case_study_report.summary_steps(list(range(5000, 100_001, 5000))) == [50_000, 75_000, 100_000]
    assert case_study_report.summary_steps(list(range(5000, 2_000_001, 5000))) == [1_000_000, 1_500_000, 2_000_000]
    assert case_study_report.summary_steps([300, 600]) == [300, 600]


def test_pooled_evaluations_keep_every_state_and_centre_their_columns():
    states = {step: np.full(2, float(step)) for step in (100, 200, 300, 400, 500)}
    pooled = case_study_figures.pool_evaluations(states, max_columns=2)
    assert list(pooled) == [200.0, 450.0]
    np.testing.assert_array_equal(pooled[450.0], [400, 400, 500, 500])
    unpooled = case_study_figures.pool_evaluations(states)  # 5 columns fit: nothing pooled
    assert list(unpooled) == list(states) and all(np.array_equal(unpooled[s], states[s]) for s in states)
    np.testing.assert_array_equal(case_study_figures.step_edges([100, 200, 300]), [50, 150, 250, 350])


STEPS = [100, 200, 300, 400]
# (agent, scheme, seed): (states near 480 out of 10 at each step of STEPS, evaluation return at every step)
FAKE_RUNS = {
    ("td3", "non-bias", 1): ([0, 0, 0, 0], -4.0),
    ("td3", "non-bias", 2): ([0, 2, 3, 1], -2.0),
    ("alh-a", "non-bias", 1): ([1, 5, 2, 6], -1.0),   # arrives at 200 (exactly half), there at the end
    ("alh-a", "non-bias", 2): ([0, 0, 7, 9], -2.0),   # arrives at 300
    ("alh-g", "bias", 1): ([0, 0, 0, 5], -3.0),       # arrives at the last step
    ("alh-g", "bias", 2): ([0, 0, 0, 0], -5.0),
    ("alh-a", "bias", 1): ([6, 2, 1, 0], -6.0),       # arrives at 100 and leaves again; its seed 2 is unfinished
}


def test_a_resumed_run_records_the_provenance_of_each_part(tmp_path, monkeypatch):
    folder = tmp_path / "alh-a__non-bias__seed1"
    folder.mkdir()
    revisions = iter([{"commit": "aaa", "clean": True}, {"commit": "bbb", "clean": False},
                      {"commit": "bbb", "clean": False}])
    monkeypatch.setattr(runner, "provenance", lambda: next(revisions))
    runner.record_part(folder)  # the first invocation, interrupted
    runner.record_part(folder)  # the one that resumed it, on other code
    runner.mark_done(folder, {"seed": 1}, wall_s=3.0, resumed=True)
    done = json.loads((folder / "done.json").read_text())
    assert done["parts"] == [{"commit": "aaa", "clean": True}, {"commit": "bbb", "clean": False}]
    assert done["provenance"]["commit"] == "bbb"
    assert runner.is_done(folder, {"seed": 1})  # the parts are no part of the run's identity


def write_fake_run(results, agent, scheme, seed, near_counts, ret, stopped=None, provenance=None):
    """A finished run folder as case_study/run.py leaves it: at each step, 10 evaluation episodes of 1 state each
    (with ``provenance``, as runs since it is recorded leave it: 2 states each, the first with its action, +1 at
    480 and -1 at 240); ``stopped``: the step at which the run stopped on a non-finite loss (it has the
    evaluations before it)."""
    folder = results / f"{agent}__{scheme}__seed{seed}"
    folder.mkdir(parents=True)
    steps = STEPS[: len(near_counts)]
    with open(folder / "eval.csv", "w") as f:
        f.write("step,mean,std," + ",".join(f"return_{i}" for i in range(10)) + "\n")
        for step in steps:
            f.write(f"{step},{ret},0.0," + ",".join([str(ret)] * 10) + "\n")
    episodes = {}
    for step, k in zip(steps, near_counts, strict=True):
        for i, state in enumerate(at_480(k)):
            key = f"step{step}_episode{i}"
            if provenance is None:
                episodes[key] = state.reshape(1, 1)
            else:
                episodes[key] = np.array([[state], [state]])
                episodes[f"{key}_actions"] = np.array([[1.0 if state == 480.0 else -1.0]])
    np.savez(folder / "eval_states.npz", **episodes)
    grid = np.linspace(0, 600, 601)
    np.savez(folder / "value_curve.npz", grid=grid, raw=grid * seed, normalised=grid / 600)
    resumed = (agent, scheme, seed) == ("alh-a", "non-bias", 2)  # finished by a resumed invocation: not timed
    done = {"agent": agent, "scheme": scheme, "seed": seed, "wall_s": 60.0 * seed, "resumed": resumed}
    if stopped is not None:
        done["stopped"] = {"step": stopped, "loss": "qf1_loss", "value": "inf"}
    if provenance is not None:
        done["provenance"] = provenance
    (folder / "done.json").write_text(json.dumps(done))


@pytest.fixture
def fake_results(tmp_path):
    results = tmp_path / "results"
    for (agent, scheme, seed), (near_counts, ret) in FAKE_RUNS.items():
        write_fake_run(results, agent, scheme, seed, near_counts, ret)
    (results / "alh-a__bias__seed2").mkdir()  # still running: no done.json, so not read
    return results


def test_tables_on_a_hand_made_results_folder(fake_results):
    markdown = case_study_report.results_markdown(case_study_runs.load_results(fake_results))
    sections = markdown.split("## ")[1:]
    assert [s.splitlines()[0] for s in sections] == [
        "Arrival at s = 480, per seed", "Arrival rate over seeds", "Return and time near s = 480 at fixed steps",
        "Where the evaluation states are at the end", "Where the value curve peaks", "Per seed, non-bias scheme",
        "Per seed, bias scheme", "Time per run", "Where the runs came from"]
    rows = [[line for line in s.splitlines() if line.startswith("|")] for s in sections]
    assert rows[0] == [
        "| scheme | agent | seed 1 | seed 2 |",
        "|---|---|---|---|",
        "| non-bias | TD3 | never | never |",
        "| non-bias | ALH-a | 200 | 300 |",
        "| bias | ALH-g | 400 | never |",
        "| bias | ALH-a | 100* |  |",  # arrived, and left 480 again by its last evaluation
    ]
    assert rows[1][2:] == [  # no bias TD3 in the folder: no p there; non-bias ALH-a 2/2 vs TD3 0/2: C(2,2)/C(4,2)
        "| non-bias | TD3 | 2 | 400 | 0 | 0.00 | [0.00, 0.66] | – | – | – | 0 |",
        "| non-bias | ALH-a | 2 | 400 | 2 | 1.00 | [0.34, 1.00] | 0.167 | 0.333 | 250 | 2 |",
        "| bias | ALH-g | 2 | 400 | 1 | 0.50 | [0.09, 0.91] | – | – | 400 | 1 |",
        "| bias | ALH-a | 1 | 400 | 1 | 1.00 | [0.21, 1.00] | – | – | 100 | 0 |",
    ]
    assert rows[2][0] == ("| scheme | agent | seeds | return @ 200 | return @ 300 | return @ 400 "
                          "| near 480 @ 200 | near 480 @ 300 | near 480 @ 400 |")
    assert rows[2][2:] == [
        "| non-bias | TD3 | 2 | -3.00 ± 1.00 | -3.00 ± 1.00 | -3.00 ± 1.00 | 0.10 ± 0.10 | 0.15 ± 0.15 | 0.05 ± 0.05 |",
        "| non-bias | ALH-a | 2 | -1.50 ± 0.50 | -1.50 ± 0.50 | -1.50 ± 0.50 | 0.25 ± 0.25 | 0.45 ± 0.25 "
        "| 0.75 ± 0.15 |",
        "| bias | ALH-g | 2 | -4.00 ± 1.00 | -4.00 ± 1.00 | -4.00 ± 1.00 | 0.00 ± 0.00 | 0.00 ± 0.00 | 0.25 ± 0.25 |",
        "| bias | ALH-a | 1 | -6.00 ± 0.00 | -6.00 ± 0.00 | -6.00 ± 0.00 | 0.20 ± 0.00 | 0.10 ± 0.00 | 0.00 ± 0.00 |",
    ]
    assert rows[3][0] == ("| scheme | agent | seeds | near 480 @ 400 | near 240 @ 400 | elsewhere @ 400 "
                          "| seeds mostly near 480 | seeds mostly near 240 |")
    assert rows[3][2:] == [  # every state of a fake run that is not at 480 is at 240
        "| non-bias | TD3 | 2 | 0.05 ± 0.05 | 0.95 ± 0.05 | 0.00 ± 0.00 | 0 | 2 |",
        "| non-bias | ALH-a | 2 | 0.75 ± 0.15 | 0.25 ± 0.15 | 0.00 ± 0.00 | 2 | 0 |",
        "| bias | ALH-g | 2 | 0.25 ± 0.25 | 0.75 ± 0.25 | 0.00 ± 0.00 | 1 | 2 |",  # seed 1: half at each
        "| bias | ALH-a | 1 | 0.00 ± 0.00 | 1.00 ± 0.00 | 0.00 ± 0.00 | 0 | 1 |",
    ]
    assert rows[4][2:] == [  # value_curve.npz of every fake run rises to s = 600, at the run's last step
        "| non-bias | TD3 | ours | 600 [600–600], 0/2 near 480 |",
        "| non-bias | ALH-a | ours | 600 [600–600], 0/2 near 480 |",
        "| bias | ALH-g | ours | 600 [600–600], 0/2 near 480 |",
        "| bias | ALH-a | ours | 600 [600–600], 0/1 near 480 |",
    ]
    assert rows[5] == [
        "| seed | TD3 | ALH-a |",
        "|---|---|---|",
        "| 1 | never; -4.0; 600 | 200; -1.0; 600 |",
        "| 2 | never; -2.0; 600 | 300; -2.0; 600 |",
    ]
    assert rows[6][2:] == ["| 1 | 400; -3.0; 600 | 100*; -6.0; 600 |", "| 2 | never; -5.0; 600 |  |"]
    assert rows[7][2:] == [
        "| non-bias | TD3 | 2 | 0 | 90 | 60–120 | 3.0 |",
        "| non-bias | ALH-a | 2 | 1 | 60 | 60–60 | 1.0 |",
        "| bias | ALH-g | 2 | 0 | 90 | 60–120 | 3.0 |",
        "| bias | ALH-a | 1 | 0 | 60 | 60–60 | 1.0 |",
    ]
    for section in sections:  # every table is followed by its legend
        assert section.rstrip().splitlines()[-1].startswith(
            ("Arrival step of each run", "'arrived'", "'return'", "Fractions of the evaluation states",
             "State s where", "Each cell",
             "Wall time of each run", "From each run's done.json"))


def fake_authors_run(seed, near_counts, ret, peak):
    """A run dict as experiments/shared/authors_runs.py builds them, evaluated at 0, at every step of STEPS and 600."""
    steps = [0, *STEPS, 600]
    return {"seed": seed, "steps": np.array(steps), "returns": np.full(len(steps), ret),
            "near": dict(zip(steps, [k / 10 for k in near_counts], strict=True)), "value_peak": {400: peak},
            "values": {}, "value_grid": np.arange(-1.0, 602.0), "wall_s": None, "states": None}


def test_the_authors_runs_sit_beside_ours_in_every_table(fake_results):
    authors = {("td3", "non-bias"): [fake_authors_run(0, [0, 0, 0, 0, 0, 0], -7.0, 100.0),
                                     fake_authors_run(1, [0, 0, 0, 0, 0, 6], -5.0, 300.0)],
               ("alh-a", "non-bias"): [fake_authors_run(0, [0, 1, 5, 1, 1, 1], 1.0, 480.0)],
               ("alh-g", "non-bias"): [fake_authors_run(0, [9] * 6, 2.0, 480.0)]}  # no run of ours: left out
    markdown = case_study_report.results_markdown(case_study_runs.load_results(fake_results), authors)
    sections = {s.splitlines()[0]: [line for line in s.splitlines() if line.startswith("|")]
                for s in markdown.split("## ")[1:]}
    assert "Arrival rate: ours against the authors' runs" in sections
    arrivals = sections["Arrival at s = 480, per seed"]
    assert arrivals[2:5] == ["| non-bias | TD3 | never | never |",
                             "| non-bias | TD3 (authors) | never | (600) |",  # after our budget of 400
                             "| non-bias | ALH-a | 200 | 300 |"]
    assert arrivals[5] == "| non-bias | ALH-a (authors) | 200 |  |"
    assert not any("ALH-g (authors)" in row for row in arrivals)
    # ALH-a: ours 2/2 and theirs 1/1 by 400: every split of the 3 arrivals over 3 runs is the observed one, p = 1;
    # TD3: ours 0/2, theirs 0/2 by 400 and 1/2 by 2M
    assert sections["Arrival rate: ours against the authors' runs"][2:] == [
        "| non-bias | TD3 | 0/2 = 0.00 [0.00, 0.66] | 0/2 = 0.00 [0.00, 0.66] | 1.000 | 1/2 = 0.50 [0.09, 0.91] |",
        "| non-bias | ALH-a | 2/2 = 1.00 [0.34, 1.00] | 1/1 = 1.00 [0.21, 1.00] | 1.000 | 1/1 = 1.00 [0.21, 1.00] |"]
    fixed = sections["Return and time near s = 480 at fixed steps"]
    assert fixed[3] == ("| non-bias | TD3 (authors) | 2 | -6.00 ± 1.00 | -6.00 ± 1.00 | -6.00 ± 1.00 "
                        "| 0.00 ± 0.00 | 0.00 ± 0.00 | 0.00 ± 0.00 |")
    assert fixed[5] == ("| non-bias | ALH-a (authors) | 1 | 1.00 ± 0.00 | 1.00 ± 0.00 | 1.00 ± 0.00 "
                        "| 0.50 ± 0.00 | 0.10 ± 0.00 | 0.10 ± 0.00 |")
    peaks = sections["Where the value curve peaks"]
    assert "| non-bias | TD3 | authors | 200 [100–300], 0/2 near 480 |" in peaks
    assert "| non-bias | ALH-a | authors | 480 [480–480], 1/1 near 480 |" in peaks


def test_agents_schemes_and_seeds_select_what_the_report_holds(fake_results, tmp_path):
    out = tmp_path / "figures"
    plot_case_study.main(["--results", str(fake_results), "--out", str(out), "--no-authors",
                          "--agents", "alh-a", "alh-g", "--schemes", "bias", "--seeds", "1"])
    rows = [line for line in (out / "results.md").read_text().split("## ")[1].splitlines() if line.startswith("|")]
    assert rows[2:] == ["| bias | ALH-g | 400 |", "| bias | ALH-a | 100* |"]
    assert not (out / "state_distribution_non-bias.png").exists()


def test_every_figure_is_written_and_modest_in_size(fake_results, tmp_path):
    out = tmp_path / "figures"
    plot_case_study.main(["--results", str(fake_results), "--out", str(out)])
    assert sorted(p.name for p in out.iterdir()) == FILES_WRITTEN
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png.name
        assert 0 < png.stat().st_size < 300_000, png.name


def test_plotting_without_results_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no finished runs"):
        plot_case_study.main(["--results", str(tmp_path)])
    with pytest.raises(SystemExit, match="there is no results folder at .*missing"):
        plot_case_study.main(["--results", str(tmp_path / "missing")])
    assert not (tmp_path / "missing").exists() and not (tmp_path / "figures").exists()
    with pytest.raises(SystemExit, match="there is no results folder at .*missing"):
        compare_reruns.main(["--original", str(tmp_path / "missing"), "--rerun", str(tmp_path)])


def test_sac_agents_run_sac_alh_and_the_td3_argv_is_unchanged(tmp_path):
    assert case_study.DEFAULT_AGENTS == ["td3", "alh-g", "alh-a"]
    grid = case_study.jobs(["td3", "alh-a", "sac", "sac-alh-g", "sac-alh-a"], ["non-bias"], [1], 50_000, 25_000,
                           5000, tmp_path)
    shared = ["--env-id", "MultiNormEnv-v0", "--batch-size", "512", "--mini-batch-size", "128",
              "--hypothesis-hidden-dim", "64", "--eval-episodes", "10", "--save-eval-states", "--save-value-curves",
              "--save-model", "--torch-threads", "1", "--no-progress", "--hidden-dim", "64", "--truncation-as-terminal"]

    def tail(agent):
        return ["--seed", "1", "--total-timesteps", "50000", "--learning-starts", "25000", "--eval-frequency", "5000",
                "--checkpoint-frequency", "20000", "--exp-name", f"{agent}__non-bias"]

    # finished runs are recognised by their argv: the TD3 agents' must stay what they were
    expected = {"td3": ("td3_alh.py", ["--no-hypothesis"]), "alh-a": ("td3_alh.py", ["--adaptive"]),
                "sac": ("sac_alh.py", ["--no-hypothesis"]), "sac-alh-g": ("sac_alh.py", []),
                "sac-alh-a": ("sac_alh.py", ["--adaptive"])}
    for (folder, argv, config), (agent, (script, flags)) in zip(grid, expected.items(), strict=True):
        assert folder.name == f"{agent}__non-bias__seed1" and config["agent"] == agent
        assert argv[0].endswith(f"cleanrl_alh/{script}") and argv[1:] == config["argv"] == [*shared, *flags,
                                                                                            *tail(agent)]


def test_record_value_curve_loads_the_critics_of_the_script_that_made_the_run(tmp_path, monkeypatch):
    sac = importlib.import_module("cleanrl_alh.sac_alh")
    loaded, import_module = [], importlib.import_module
    monkeypatch.setattr(importlib, "import_module", lambda name: loaded.append(name) or import_module(name))
    folder = tmp_path / "sac-alh-a__non-bias__seed1"
    sac.main(sac.Args(env_id="MultiNormEnv-v0", adaptive=True, total_timesteps=200, learning_starts=100,
                      batch_size=32, buffer_size=1000, hidden_dim=16, hypothesis_hidden_dim=16, eval_frequency=100,
                      eval_episodes=1, save_model=True, save_value_curves=True, progress=False, cuda=False,
                      runs_dir=str(folder / "runs")))
    case_study.record_value_curve(folder)
    assert [name for name in loaded if name.startswith("cleanrl_alh.")] == ["cleanrl_alh.sac_alh"]
    with np.load(folder / "value_curve.npz") as v, np.load(folder / "value_curves.npz") as every:
        assert every["steps"].tolist() == [100, 200]
        np.testing.assert_allclose(every["raw"][-1], v["raw"], rtol=1e-6)  # SAC's soft Q networks, 16 wide


def test_input_scale_table_and_runs_stopped_on_a_non_finite_loss(tmp_path):
    results = tmp_path / "results"
    for agent, seed, near_counts, stopped in [("td3", 1, [0, 0, 0, 0], None), ("td3", 2, [0, 1, 0, 0], None),
                                              ("td3-scaled", 1, [0, 6, 6, 6], None), ("td3-scaled", 2, [0] * 4, None),
                                              ("alh-g-scaled", 1, [6, 6, 6, 6], None),
                                              ("sac", 1, [0, 5, 5, 5], None), ("sac-raw", 1, [0, 6], 250)]:
        write_fake_run(results, agent, "non-bias", seed, near_counts, -1.0, stopped=stopped)
    runs = case_study_runs.load_results(results)
    assert [r["stopped"] for r in runs[("sac-raw", "non-bias")]] == [250]
    markdown = case_study_report.results_markdown(runs)
    sections = {s.splitlines()[0]: [line for line in s.splitlines() if line.startswith("|")]
                for s in markdown.split("## ")[1:]}
    # the stopped run arrived at 200 before its stop, and counts as not arrived
    assert sections["Arrival at s = 480, per seed"][2:] == [
        "| non-bias | TD3 | never | never |", "| non-bias | TD3 scaled | 200 | never |",
        "| non-bias | ALH-g scaled | 100 |  |", "| non-bias | SAC | 200 |  |",
        "| non-bias | SAC raw | stopped at 250 |  |"]
    # ALH-g scaled is compared with TD3 scaled (1/1 against 1/2: p = 2/3), not with TD3 on raw states
    assert sections["Arrival rate over seeds"][2:] == [
        "| non-bias | TD3 | 2 | 400 | 0 | 0.00 | [0.00, 0.66] | – | – | – | 0 |",
        "| non-bias | TD3 scaled | 2 | 400 | 1 | 0.50 | [0.09, 0.91] | – | – | 200 | 1 |",
        "| non-bias | ALH-g scaled | 1 | 400 | 1 | 1.00 | [0.21, 1.00] | 0.667 | 1.000 | 100 | 1 |",
        "| non-bias | SAC | 1 | 400 | 1 | 1.00 | [0.21, 1.00] | – | – | 200 | 1 |",
        "| non-bias | SAC raw | 1 (1 stopped) | 200 | 0 | 0.00 | [0.00, 0.79] | – | – | – | 0 |"]
    # scaled 1/2 against raw 0/2: the one arrival lands in the scaled group with probability 1/2
    assert sections["Input scale: the same agent on raw and on scaled states"][2:] == [
        "| non-bias | TD3 | 0/2 = 0.00 [0.00, 0.66] | 1/2 = 0.50 [0.09, 0.91] | 0.500 | 1.000 |",
        "| non-bias | SAC | 0/1 = 0.00 [0.00, 0.79] | 1/1 = 1.00 [0.21, 1.00] | 0.500 | 1.000 |"]
    # the fixed-step table has no row for a group whose only run stopped, and keeps the budget of the others
    fixed = sections["Return and time near s = 480 at fixed steps"]
    assert fixed[0].startswith("| scheme | agent | seeds | return @ 200 | return @ 300 | return @ 400 |")
    assert not any("SAC raw" in row for row in fixed)
    assert sections["Per seed, non-bias scheme"][2].endswith("| stopped at 250; -1.0; 600 |")  # seed 1


def test_figures_draw_no_panel_for_an_agent_without_runs_under_a_scheme(fake_results):
    runs = case_study_runs.load_results(fake_results)  # non-bias: TD3, ALH-a; bias: ALH-g, ALH-a
    fig, groups = case_study_figures.scheme_agent_grid(runs, "title")
    assert [(agent, scheme) for _, agent, scheme, _ in groups] == [
        ("td3", "non-bias"), ("alh-a", "non-bias"), ("alh-g", "bias"), ("alh-a", "bias")]
    assert sum(ax.axison for ax in fig.axes) == 4  # a 2 x 2 grid: no empty panel for bias TD3
    figures.plt.close(fig)


ORIGIN = {"commit": "a" * 40, "clean": True, "cpu": "AMD EPYC", "torch": "2.13.0+cpu", "gymnasium": "1.4.0",
          "mujoco": "4.1.0", "numpy": "2.4.6"}


def test_every_agent_table_the_planned_comparisons_and_where_the_runs_came_from(tmp_path):
    """Scaled TD3 arrives in both seeds, ALH-g scaled in none, ALH-g scaled with M on raw states in one: the tables
    say so with exact Wilson intervals and Fisher p values, and name the revisions and CPUs."""
    results = tmp_path / "results"
    for seed in (1, 2):
        write_fake_run(results, "td3-scaled", "non-bias", seed, [0, 6, 7, 9], 2.0)
        write_fake_run(results, "alh-g-scaled", "non-bias", seed, [0, 0, 0, 0], -1.0)
        write_fake_run(results, "alh-g-scaled-m-raw", "non-bias", seed, [0, 0, 0, 9 * (seed == 1)], 1.0,
                       provenance={**ORIGIN, "clean": seed == 1})
    runs = case_study_runs.load_results(results)
    arms = case_study_report.arms_table(runs).splitlines()
    assert arms[2].startswith("| TD3 scaled | scaled | – | 2/2 = 1.00 [0.34, 1.00] | 2 | 0 | 2.00 ± 0.00 |")
    assert arms[3].startswith("| ALH-g scaled | scaled | scaled | 0/2 = 0.00 [0.00, 0.66] | 0 | 2 | -1.00 ± 0.00 |")
    assert arms[4].startswith("| ALH-g scaled, M raw | scaled | raw | 1/2 = 0.50 [0.09, 0.91] | 1 | 1 | 1.00 ± 0.00 |")
    planned = case_study_report.planned_table(runs).splitlines()
    # both planned comparisons whose agents are here: 1/2 against 0/2 and against 2/2, each p = 1 by Fisher
    assert planned[2] == ("| ALH-g scaled, M raw | ALH-g scaled | M's input (raw against scaled), scaled networks "
                          "| 1/2 = 0.50 [0.09, 0.91] | 0/2 = 0.00 [0.00, 0.66] | 1.000 | 1.000 |")
    assert planned[3].startswith("| ALH-g scaled, M raw | TD3 scaled | a hypothesis from M on raw states, or none")
    assert len(planned) == 6 and planned[5].startswith("2 of the 13 comparisons planned")
    assert "Holm's method over the 2 comparisons here" in planned[5]
    origin = case_study_report.origins_table(runs).splitlines()
    assert origin[2] == "| non-bias | TD3 scaled | 2 | not recorded | – | – |"
    assert origin[4] == ("| non-bias | ALH-g scaled, M raw | 2 | aaaaaaa, aaaaaaa (changed tree) | AMD EPYC "
                         "| 2.13.0+cpu, 1.4.0, 4.1.0, 2.4.6 |")
    # the state-action pairs: each episode's first state beside its action
    states, actions = runs[("alh-g-scaled-m-raw", "non-bias")][0]["state_actions"][400]
    assert sorted(zip(states.tolist(), actions.tolist(), strict=True)) == [(240.0, -1.0)] + [(480.0, 1.0)] * 9
    assert runs[("td3-scaled", "non-bias")][0]["state_actions"] == {}


def test_actions_recovered_from_the_states_are_the_executed_ones(tmp_path):
    """Runs from before evaluation actions were saved get them from the states' changes (MultiNormEnv moves
    s' = s + clip(a)): on real episodes, raw and through the [-1, 1] map of scaled runs, within 1e-4 of the
    executed actions, and the run is marked as not having saved them."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers MultiNormEnv-v0)

    env = gym.make("MultiNormEnv-v0")
    rng = np.random.default_rng(0)
    saved, bare = {}, {}
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        states, actions = [obs], []
        done = False
        while not done:
            action = rng.uniform(-8.0, 8.0, size=1).astype(np.float32)  # beyond the bound: the env clips it
            obs, _, terminated, truncated, _ = env.step(action)
            states.append(obs)
            actions.append(np.clip(action, -6.0, 6.0))
            done = terminated or truncated
        states = np.array(states, dtype=np.float32)
        if episode == 2:  # the raw state a scaled run saves: through (s - 300) / 300 and back, in float32
            states = (((states - 300) / np.float32(300)).astype(np.float32) * np.float32(300) + 300).astype(np.float32)
        key = f"step5000_episode{episode}"
        saved.update({key: states, f"{key}_actions": np.array(actions)})
        bare[key] = states
    np.savez(tmp_path / "saved.npz", **saved)
    np.savez(tmp_path / "bare.npz", **bare)
    expected_states, expected_actions = runs_module.read_state_actions(tmp_path / "saved.npz")[5000]
    states, actions = runs_module.read_state_actions(tmp_path / "bare.npz", case_study_runs.executed_actions)[5000]
    assert len(actions) == len(expected_actions) > 100
    np.testing.assert_array_equal(states, expected_states)
    assert np.abs(actions - expected_actions).max() < 1e-4
    assert runs_module.read_state_actions(tmp_path / "bare.npz") == {}
    saved_arrays = runs_module.read_eval_arrays(tmp_path / "saved.npz")
    assert case_study_runs.saved_actions(saved_arrays)
    assert not case_study_runs.saved_actions(runs_module.read_eval_arrays(tmp_path / "bare.npz"))
    from_arrays = runs_module.read_state_actions(saved_arrays)[5000]  # the arrays read once give what the file gives
    np.testing.assert_array_equal(from_arrays[0], expected_states)
    np.testing.assert_array_equal(from_arrays[1], expected_actions)
    assert runs_module.read_eval_states(saved_arrays).keys() == runs_module.read_eval_states(
        tmp_path / "saved.npz").keys() == {5000}


def test_compare_reruns_finds_identical_and_changed_runs(tmp_path, capsys):
    """compare_reruns.py: a copied run is identical; one whose later returns changed differs from that step on,
    by that much, with both arrivals; runs of only one folder are left out."""
    from experiments import compare_reruns

    original, rerun = tmp_path / "original", tmp_path / "rerun"
    for seed in (1, 2, 3):
        write_fake_run(original, "alh-g", "non-bias", seed, [0, 9, 9], -1.0)
    for seed in (1, 2):
        shutil.copytree(original / f"alh-g__non-bias__seed{seed}", rerun / f"alh-g__non-bias__seed{seed}")
    write_fake_run(rerun / "x", "alh-g", "non-bias", 2, [0, 0, 9], -1.0)  # seed 2 again, later arrival
    changed = rerun / "alh-g__non-bias__seed2"
    shutil.rmtree(changed)
    shutil.move(rerun / "x" / "alh-g__non-bias__seed2", changed)
    rows = (changed / "eval.csv").read_text().splitlines()
    rows[3] = rows[3].replace("-1.0", "-1.25")
    (changed / "eval.csv").write_text("\n".join(rows) + "\n")
    text = compare_reruns.main(["--original", str(original), "--rerun", str(rerun)]).splitlines()
    assert text[2] == f"| ALH-g | non-bias | 1 | {STEPS[2]} | identical | – | 0 | 200, 200 |"
    assert text[3] == f"| ALH-g | non-bias | 2 | {STEPS[2]} | differs | {STEPS[2]} | 0.25 | 200, {STEPS[2]} |"
    assert text[-1] == "ALH-g (non-bias): 1 of 2 runs identical, 1 of 2 with the same arrival step."
    for run in (rerun / "alh-g__non-bias__seed1", rerun / "alh-g__non-bias__seed2"):  # shorter reruns, no states
        (run / "eval_states.npz").unlink()
        (run / "eval.csv").write_text("\n".join((run / "eval.csv").read_text().splitlines()[:3]) + "\n")
    text = compare_reruns.main(["--original", str(original), "--rerun", str(rerun)]).splitlines()
    assert text[2] == f"| ALH-g | non-bias | 1 | {STEPS[1]} | identical | – | 0 | – |"
    assert text[3] == f"| ALH-g | non-bias | 2 | {STEPS[1]} | identical | – | 0 | – |"  # differs after STEPS[1]
    assert text[-1] == "ALH-g (non-bias): 2 of 2 runs identical."
    longer = original / "alh-g__non-bias__seed1" / "eval.csv"
    longer.write_text("\n".join(longer.read_text().splitlines()[:2]) + "\n")
    with pytest.raises(SystemExit, match="did not evaluate at"):
        compare_reruns.main(["--original", str(original), "--rerun", str(rerun)])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="no finished run"):
        compare_reruns.main(["--original", str(original), "--rerun", str(tmp_path / "empty")])


def test_an_agent_in_two_results_folders_is_refused_unless_left_out(tmp_path):
    """case_study/plot.py counts no run twice: an agent and scheme in two --results folders is an error, except
    where --agents leaves that agent out of the report."""
    first, second = tmp_path / "first", tmp_path / "second"
    for folder in (first, second):
        write_fake_run(folder, "td3", "non-bias", 1, [0, 0, 0, 0], -4.0)
    write_fake_run(first, "alh-g", "non-bias", 1, [0, 9, 9, 9], 1.0)
    with pytest.raises(SystemExit, match="td3 under the non-bias scheme is in two --results folders"):
        plot_case_study.main(["--results", str(first), str(second), "--no-authors", "--out", str(tmp_path / "a")])
    plot_case_study.main(["--results", str(first), str(second), "--agents", "alh-g", "--no-authors",
                          "--out", str(tmp_path / "b")])
    assert "| non-bias | ALH-g |" in (tmp_path / "b" / "results.md").read_text()
    assert "| TD3 |" not in (tmp_path / "b" / "results.md").read_text()
