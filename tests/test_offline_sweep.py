"""The offline grid (paper App. C) of sweep.py and its report (offline/report.py), without running the agent:
job building is checked on its argv, folders and configs; the aggregation on hand-made eval.csv files."""

import math
import shutil
import sys

import numpy as np
import pytest

from cleanrl_alh.plumbing.eval_csv import RETURN, SCORE
from experiments import aggregate, compare_reruns, sweep
from experiments.offline import grid as offline_grid
from experiments.offline import report as offline_report
from experiments.shared import runner, stats
from experiments.shared.runs import sweep_curves, value_column


def offline_jobs(tmp_path, *flags):
    return offline_grid.build_offline_jobs(sweep.parse_args(["--results", str(tmp_path), *flags]))


def test_offline_methods_map_to_the_agent_flags():
    assert offline_grid.OFFLINE_METHODS == {
        "alh-bc": [], "alh": ["--no-bc"], "td3-bc": ["--no-hypothesis"], "bc": ["--bc-only"],
        "alh-bc-no-detach": ["--no-detach"], "alh-bc-no-localization": ["--no-localization"],
        "alh-bc-no-adaptation": ["--no-adaptation"], "alh-no-detach": ["--no-bc", "--no-detach"],
        "alh-no-localization": ["--no-bc", "--no-localization"], "alh-no-adaptation": ["--no-bc", "--no-adaptation"]}


def test_offline_small_preset_one_folder_per_dataset_method_and_seed(tmp_path):
    jobs = offline_jobs(tmp_path, "--preset", "offline-small")
    assert len(jobs) == 3 * 4 * 3
    assert len({folder for folder, _, _ in jobs}) == len(jobs)
    by_name = {folder.name: (folder, argv, config) for folder, argv, config in jobs}
    folder, argv, config = by_name["alh-small.hopper.medium-replay-v0__alh__seed3"]
    assert folder.parent == tmp_path
    assert argv[0].endswith("cleanrl_alh/td3_bc_alh.py")
    assert argv[1:] == ["--dataset-id", "alh-small/hopper/medium-replay-v0", "--no-bc", "--seed", "3",
                        "--total-timesteps", "10000", "--eval-frequency", "1000", "--eval-episodes", "5",
                        "--torch-threads", "1", "--checkpoint-frequency", "5000", "--exp-name", "alh",
                        "--no-progress", "--no-cuda"]
    assert config == {"dataset_id": "alh-small/hopper/medium-replay-v0", "method": "alh", "seed": 3,
                      "argv": argv[1:]}
    for method, flags in (("alh-bc", []), ("td3-bc", ["--no-hypothesis"]), ("bc", ["--bc-only"])):
        argv = by_name[f"alh-small.hopper.random-v0__{method}__seed1"][1]
        assert argv[3:3 + len(flags)] == flags and argv[3 + len(flags)] == "--seed"


def test_ablations_on_request_and_on_the_paper_halfcheetah_datasets(tmp_path):
    small = offline_jobs(tmp_path, "--preset", "offline-small", "--ablations")
    assert len(small) == 3 * 10 * 3
    (job,) = [j for j in small if j[0].name == "alh-small.hopper.medium-v0__alh-bc-no-detach__seed2"]
    assert "--no-detach" in job[1] and "--no-bc" not in job[1]
    (job,) = [j for j in small if j[0].name == "alh-small.hopper.medium-v0__alh-no-adaptation__seed2"]
    assert "--no-adaptation" in job[1] and "--no-bc" in job[1]

    paper = offline_jobs(tmp_path, "--preset", "offline-paper")
    datasets = {config["dataset_id"] for _, _, config in paper}
    assert len(datasets) == 15 and all(d.startswith("alh-d4rl/") and d.endswith("-v0") for d in datasets)
    assert {config["seed"] for _, _, config in paper} == {1, 2, 3, 4, 5}
    ablated = {config["dataset_id"] for _, _, config in paper if config["method"] in offline_grid.OFFLINE_ABLATIONS}
    assert ablated == {f"alh-d4rl/halfcheetah/{q}-v0" for q in offline_grid.D4RL_QUALITIES}
    assert len(paper) == (15 * 4 + 5 * 6) * 5
    argv = paper[0][1]
    assert argv[argv.index("--total-timesteps") + 1] == "1000000"
    assert argv[argv.index("--eval-frequency") + 1] == "5000" and argv[argv.index("--eval-episodes") + 1] == "10"
    assert len(offline_jobs(tmp_path, "--preset", "offline-paper", "--no-ablations")) == 15 * 4 * 5


def test_namespace_methods_and_gpu_overrides(tmp_path):
    jobs = offline_jobs(tmp_path, "--preset", "offline-paper", "--namespace", "mujoco", "--datasets",
                        "hopper/simple-v0", "alh-d4rl/walker2d/medium-v0", "--methods", "td3-bc", "--seeds", "1",
                        "--gpus-per-run", "0.5", "--ablation-envs", "walker2d")
    assert [j[0].name for j in jobs] == ["mujoco.hopper.simple-v0__td3-bc__seed1",
                                         "mujoco.walker2d.medium-v0__td3-bc__seed1",
                                         *[f"mujoco.walker2d.medium-v0__{m}__seed1"
                                           for m in offline_grid.OFFLINE_ABLATIONS]]
    assert all("--no-cuda" not in argv for _, argv, _ in jobs)


@pytest.mark.parametrize("preset, flag", [("offline-small", "--envs"), ("offline-small", "--learning-starts"),
                                          ("small", "--datasets"), ("paper", "--namespace")])
def test_flags_of_the_other_setting_are_refused(preset, flag, capsys):
    with pytest.raises(SystemExit):
        sweep.parse_args(["--preset", preset, flag, "1"])
    assert "cannot be used with" in capsys.readouterr().err


STAND_IN = """import sys, pathlib
a = sys.argv[1:]
get = lambda k: a[a.index(k) + 1]
run = pathlib.Path(get("--runs-dir")) / (get("--exp-name") + "__" + get("--seed"))
run.mkdir(parents=True)
bonus = 0 if get("--exp-name") == "alh-bc" else -5
steps = range(int(get("--eval-frequency")), int(get("--total-timesteps")) + 1, int(get("--eval-frequency")))
rows = [f"{s},{s},0,{s / 100 + bonus + int(get('--seed'))},0,{s}" for s in steps]
(run / "eval.csv").write_text("step,mean,std,score_mean,score_std,return_0\\n" + "\\n".join(rows) + "\\n")
"""


def test_offline_jobs_run_skip_and_aggregate_with_a_stand_in_agent(tmp_path):
    script = tmp_path / "stand_in.py"
    script.write_text(STAND_IN)
    results = tmp_path / "results"
    jobs = [(folder, [str(script), *argv[1:]], config) for folder, argv, config in offline_jobs(
        results, "--preset", "offline-small", "--datasets", "alh-small/hopper/medium-v0", "--methods", "alh-bc",
        "td3-bc", "--seeds", "2", "--total-timesteps", "300", "--eval-frequency", "100")]
    assert runner.run_all(jobs, 2, finish=sweep.collect_results) == []
    folder = results / "alh-small.hopper.medium-v0__td3-bc__seed2"
    assert (folder / "eval.csv").read_text().splitlines()[1] == "100,100,0,-2.0,0,100"
    stamp = (folder / "done.json").stat().st_mtime_ns
    assert runner.run_all(jobs, 2, finish=sweep.collect_results) == []
    assert (folder / "done.json").stat().st_mtime_ns == stamp  # finished runs are skipped
    out = tmp_path / "out"
    aggregate.main(["--results", str(results), "--out", str(out)])
    text = (out / "results.md").read_text()
    # alh-bc: seeds' scores 1 + s/100 and 2 + s/100, best at 300: 4.5 +- 0.5; td3-bc 5 lower
    assert "| alh-small/hopper/medium-v0 | 4.50 ± 0.50 | -0.50 ± 0.50 |" in text
    assert (out / "offline_curves.png").stat().st_size > 0


def write_run(results, dataset, method, seed, scores, steps=(1000, 2000, 3000), with_scores=True):
    """A finished offline run folder; its raw return column is 10 x score + 7, so a mix-up shows."""
    folder = results / f"{dataset.replace('/', '.')}__{method}__seed{seed}"
    folder.mkdir(parents=True)
    if with_scores:
        lines = ["step,mean,std,score_mean,score_std,return_0"]
        lines += [f"{s},{10 * x + 7},0,{x},0,{10 * x + 7}" for s, x in zip(steps, scores, strict=True)]
    else:
        lines = ["step,mean,std,return_0"] + [f"{s},{x},0,{x}" for s, x in zip(steps, scores, strict=True)]
    (folder / "eval.csv").write_text("\n".join(lines) + "\n")
    (folder / "done.json").write_text("{}")


MEDIUM, RANDOM, WALKER = "alh-small/hopper/medium-v0", "alh-small/hopper/random-v0", "alh-small/walker2d/medium-v0"
CURVES = {
    (MEDIUM, "alh-bc"): ([10, 50, 40], [30, 70, 40]),  # mean [20, 60, 40]: best 60, std of [50, 70] = 10
    (MEDIUM, "td3-bc"): ([20, 30, 60], [20, 50, 50]),  # mean [20, 40, 55]: best 55, std of [60, 50] = 5
    (RANDOM, "alh-bc"): ([1, 2, 3], [3, 4, 5]),  # mean [2, 3, 4]: best 4, std 1
    (RANDOM, "td3-bc"): ([5, 5, 5], [5, 5, 5]),  # best 5, std 0
    (WALKER, "alh-bc"): ([10, 20, 30], [10, 20, 30]),  # best 30, std 0
    (WALKER, "td3-bc"): ([40, 40, 40], [20, 20, 20]),  # mean [30, 30, 30]: first best 30, std 10
}


def write_curves(results, curves, **kwargs):
    for (dataset, method), seeds in curves.items():
        for seed, scores in enumerate(seeds, 1):
            write_run(results, dataset, method, seed, scores, **kwargs)
    return results


def test_table3_best_of_the_seed_mean_and_its_averages_known_by_hand(tmp_path):
    runs = offline_report.as_datasets(sweep_curves(write_curves(tmp_path, CURVES)))
    assert list(runs) == [RANDOM, MEDIUM, WALKER]  # environment, then D4RL quality order
    t3 = offline_report.table3(runs)
    assert t3[MEDIUM] == {"alh-bc": pytest.approx((60, 10)), "td3-bc": pytest.approx((55, 5))}
    assert t3[RANDOM] == {"alh-bc": pytest.approx((4, 1)), "td3-bc": pytest.approx((5, 0))}
    assert t3[WALKER] == {"alh-bc": pytest.approx((30, 0)), "td3-bc": pytest.approx((30, 10))}
    averages = dict(offline_report.table3_averages(t3, ["alh-bc", "td3-bc"]))
    assert averages["Avg hopper"] == pytest.approx({"alh-bc": 32, "td3-bc": 30})
    assert averages["Avg walker2d"] == pytest.approx({"alh-bc": 30, "td3-bc": 30})
    assert averages["Avg all"] == pytest.approx({"alh-bc": 94 / 3, "td3-bc": 30})


def test_final_score_iqm_and_probability_of_improvement_known_by_hand(tmp_path):
    runs = offline_report.as_datasets(sweep_curves(write_curves(tmp_path, CURVES)))
    finals = offline_report.by_variant(stats.final_values(runs))  # normalised already: no min-max
    np.testing.assert_allclose(finals["td3-bc"][MEDIUM], [60, 50])
    # alh-bc finals [40, 40, 3, 5, 30, 30]: the middle four of the sorted six are 5, 30, 30, 40
    iqm, lo, hi = stats.iqm_with_ci(finals["alh-bc"])
    assert iqm == pytest.approx(26.25) and lo <= iqm <= hi
    assert stats.iqm_with_ci(finals["td3-bc"])[0] == pytest.approx(28.75)  # 5, 20, 40, 50 of [5, 5, 20, 40, 50, 60]
    # P(alh-bc > td3-bc): medium [40, 40] vs [60, 50] 0; random [3, 5] vs [5, 5] two ties of four 0.25;
    # walker [30, 30] vs [40, 20] 0.5; mean 0.25
    p, lo, hi = stats.improvement_with_ci(finals["alh-bc"], finals["td3-bc"])
    assert p == pytest.approx(0.25) and lo <= p <= hi


def test_offline_report_tables_and_the_papers_reference_row(tmp_path):
    results = write_curves(tmp_path / "results", CURVES)
    out = tmp_path / "out"
    aggregate.main(["--results", str(results), "--out", str(out)])
    text = (out / "results.md").read_text()
    assert "## Table 3: best seed-averaged D4RL-normalised score" in text
    assert "| dataset | ALH+BC | TD3+BC |" in text  # only the methods of the grid, in the paper's order
    assert "| alh-small/hopper/medium-v0 | 60.00 ± 10.00 | 55.00 ± 5.00 |" in text
    assert "| Avg hopper | 32.00 | 30.00 |" in text and "| Avg all | 31.33 | 30.00 |" in text
    paper_row = next(line for line in text.splitlines() if "*74.63*" in line)
    assert "not ours" in paper_row and "*76.80*" in paper_row
    assert "| ALH+BC > TD3+BC | 0.25 |" in text
    assert "Table 4" not in text and "Table 1" not in text
    assert (out / "offline_curves.png").stat().st_size > 0 and not (out / "offline_ablations.png").exists()


ABLATED = {
    (MEDIUM, "alh-bc-no-detach"): ([10, 30, 20], [10, 10, 20]),  # mean [10, 20, 20] vs full [20, 60, 40]
    (WALKER, "alh-bc-no-adaptation"): ([15, 30, 45], [15, 30, 45]),  # mean [15, 30, 45] vs full [10, 20, 30]
}


def test_table4_percent_of_the_full_alh_bc_known_by_hand(tmp_path):
    results = write_curves(tmp_path / "results", {**CURVES, **ABLATED})
    t4 = offline_report.table4(offline_report.as_datasets(sweep_curves(results)))
    assert list(t4) == [MEDIUM, WALKER, offline_report.ALL_DATASETS]  # the random dataset has no ablation
    assert t4[MEDIUM][("Max", "our")] == pytest.approx(100)
    assert t4[MEDIUM][("Max", "no-detach")] == pytest.approx(100 * 20 / 60)
    assert t4[MEDIUM][("Average", "no-detach")] == pytest.approx(100 * (50 / 3) / 40)
    assert t4[WALKER][("Max", "no-adaptation")] == pytest.approx(150)
    assert t4[WALKER][("Average", "no-adaptation")] == pytest.approx(150)
    assert t4[offline_report.ALL_DATASETS][("Max", "no-detach")] == pytest.approx(100 * 20 / 60)  # one dataset has it
    assert list(t4[offline_report.ALL_DATASETS]) == [("Max", "our"), ("Max", "no-detach"), ("Max", "no-adaptation"),
                                   ("Average", "our"), ("Average", "no-detach"), ("Average", "no-adaptation")]
    out = tmp_path / "out"
    aggregate.main(["--results", str(results), "--out", str(out)])
    text = (out / "results.md").read_text()
    assert "| Max | no detach | 33.33% | - | 33.33% |" in text
    assert "| Average | no adaptation | - | 150.00% | 150.00% |" in text
    assert "| ALH+BC, no detach > TD3+BC |" in text
    assert (out / "offline_ablations.png").stat().st_size > 0


def test_raw_return_fallback_without_reference_scores(tmp_path):
    curves = {key: seeds for key, seeds in CURVES.items() if key[0] == MEDIUM}
    results = write_curves(tmp_path / "results", curves, with_scores=False)
    write_run(results, RANDOM, "alh-bc", 1, [1, 2, 3])  # one run with scores does not make a mix
    assert value_column(results) == RETURN
    out = tmp_path / "out"
    aggregate.main(["--results", str(results), "--out", str(out)])
    text = (out / "results.md").read_text()
    assert "## Table 3: best seed-averaged evaluation return (raw returns: the datasets have no reference scores)" \
        in text
    assert "| alh-small/hopper/medium-v0 | 60.00 ± 10.00 | 55.00 ± 5.00 |" in text
    assert "| alh-small/hopper/random-v0 | 37.00 ± 0.00 | - |" in text  # its raw mean column: 10 x 3 + 7
    assert "not comparable with raw returns" in text and "*74.63*" not in text
    assert "Final raw returns: no reference scores" in text
    assert "n/a (a task has one run)" in text  # the random dataset has a single run: no bootstrap interval


def test_online_folders_are_not_taken_for_offline(tmp_path):
    (tmp_path / "Hopper-v4__td3-plain__seed1").mkdir()
    runs = {"Hopper-v4": {"td3-plain": {}}, "alh-small.hopper.random-v0": {"td3-bc": {}}}
    assert not offline_report.is_offline(runs, RETURN)
    assert offline_report.is_offline({"alh-small.hopper.random-v0": {"td3-bc": {}}}, RETURN)
    assert offline_report.is_offline(runs, SCORE)


def test_single_run_strata_have_no_bootstrap_interval():
    point, lo, hi = stats.iqm_with_ci({"a": np.array([1.0]), "b": np.array([2.0, 3.0])})
    assert point == pytest.approx(2.0) and math.isnan(lo) and math.isnan(hi)


def test_aggregate_imports_the_sweep_when_run_as_a_script_from_anywhere(tmp_path):
    import subprocess

    done = subprocess.run([sys.executable, "-m", "experiments.aggregate", "--help"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "Table 3" in done.stdout


def test_compare_reruns_reads_offline_files_by_column_name(tmp_path):
    """compare_reruns on offline runs: the score columns count for whether two files are the same, never as an
    episode's return; a rerun without them (other columns) is refused."""
    original, rerun = tmp_path / "original", tmp_path / "rerun"
    write_run(original, MEDIUM, "alh-bc", 1, [1, 2, 3])
    write_run(rerun, MEDIUM, "alh-bc", 1, [1, 2, 3])
    changed = rerun / "alh-small.hopper.medium-v0__alh-bc__seed1" / "eval.csv"
    rows = changed.read_text().splitlines()
    rows[2] = "2000,27,0,40,0,27"  # the same return, another score (another reference return, say)
    changed.write_text("\n".join(rows) + "\n")
    text = compare_reruns.main(["--original", str(original), "--rerun", str(rerun)]).splitlines()
    assert text[2] == "| alh-small.hopper.medium-v0 | alh-bc | 1 | 3000 | differs | 2000 | 0 | – |"
    shutil.rmtree(rerun)
    write_run(rerun, MEDIUM, "alh-bc", 1, [1, 2, 3], with_scores=False)
    with pytest.raises(SystemExit, match="did not evaluate at"):
        compare_reruns.main(["--original", str(original), "--rerun", str(rerun)])
