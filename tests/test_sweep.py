import json
import subprocess
import sys

import numpy as np
import pytest

from experiments import aggregate, sweep
from experiments.mujoco import family_h
from experiments.mujoco import grid as mujoco_grid
from experiments.mujoco import report as online_report
from experiments.shared import provenance, runner, stats
from experiments.shared.runs import sweep_curves

TINY = ["--envs", "MultiNormEnv-v0", "--variants", "td3-plain", "td3-alh-a", "--seeds", "1",
        "--total-timesteps", "400", "--learning-starts", "300", "--eval-frequency", "200", "--eval-episodes", "1",
        "--checkpoint-frequency", "200"]


def finished(results):
    return sorted(p.name for p in results.iterdir() if (p / "done.json").is_file())


def test_variants_cover_every_agent_and_every_ablation():
    assert len(mujoco_grid.VARIANTS) == 27 + 4  # and the HalfCheetah grid's four input controls, on TD3
    assert mujoco_grid.VARIANTS["td3-alh-a-norm-m-raw"] == ("td3", ["--adaptive", "--normalize-obs",
                                                              "--hypothesis-input-scale", "raw"])
    assert mujoco_grid.VARIANTS["td3-alh-a-no-adaptation"] == ("td3", ["--adaptive", "--no-adaptation"])
    assert mujoco_grid.VARIANTS["ddpg-plain"] == ("ddpg", ["--no-hypothesis"])
    assert mujoco_grid.VARIANTS["sac-plain"] == ("sac", ["--no-hypothesis"])
    assert mujoco_grid.VARIANTS["sac-alh-g-no-detach"] == ("sac", ["--no-detach"])
    assert len(sweep.PRESETS["paper"]["envs"]) == 8 and sweep.PRESETS["paper"]["seeds"] == 10
    # the paper's grid is TD3 and DDPG only: SAC variants did not change its jobs
    assert len(sweep.PRESETS["paper"]["variants"]) == 18
    assert not any(v.startswith("sac") for v in sweep.PRESETS["paper"]["variants"])


def test_sac_preset_runs_sac_alh_with_sac_defaults(tmp_path):
    jobs = mujoco_grid.build_jobs(sweep.parse_args(["--preset", "sac-halfcheetah-50k", "--results", str(tmp_path)]))
    assert [folder.name for folder, _, _ in jobs] == [f"HalfCheetah-v4__{v}__seed{s}" for s in (1, 2, 3)
                                                      for v in ("sac-plain", "sac-alh-a")]
    folder, argv, config = jobs[1]
    assert argv[0].endswith("cleanrl_alh/sac_alh.py") and argv[1:] == config["argv"] == [
        "--env-id", "HalfCheetah-v4", "--adaptive", "--seed", "1", "--total-timesteps", "50000",
        "--learning-starts", "5000", "--eval-frequency", "5000", "--eval-episodes", "10", "--torch-threads", "1",
        "--checkpoint-frequency", "5000", "--exp-name", "sac-alh-a", "--no-progress", "--no-cuda"]
    assert "--no-hypothesis" in jobs[0][1] and not any("--truncation-as-terminal" in a for _, a, _ in jobs)
    (ablation,) = mujoco_grid.build_jobs(sweep.parse_args(["--preset", "sac-halfcheetah-50k", "--variants",
                                                     "sac-alh-a-no-localization", "--seeds", "1",
                                                     "--results", str(tmp_path)]))
    assert ablation[1][0].endswith("sac_alh.py") and ablation[1][3:5] == ["--adaptive", "--no-localization"]


def test_first_seed_gives_fresh_seeds_whose_runs_are_those_of_the_same_seed_in_a_grid_from_seed_1(tmp_path):
    base = ["--preset", "halfcheetah-150k-norm", "--variants", "td3-plain", "td3-alh-a", "--results", str(tmp_path)]
    fresh = mujoco_grid.build_jobs(sweep.parse_args([*base, "--first-seed", "11", "--seeds", "2"]))
    assert [f.name for f, _, _ in fresh] == [f"HalfCheetah-v4__{v}__seed{s}" for s in (11, 12)
                                             for v in ("td3-plain", "td3-alh-a")]
    from_one = {f.name: (argv, config) for f, argv, config in
                mujoco_grid.build_jobs(sweep.parse_args([*base, "--seeds", "12"]))}
    assert all(from_one[f.name] == (argv, config) for f, argv, config in fresh)
    with pytest.raises(SystemExit):
        sweep.parse_args([*base, "--first-seed", "0"])


def test_paper_preset_treats_truncation_as_terminal_and_small_bootstraps(tmp_path):
    # the authors' gym v3 code stored done_bool = float(done): a time-limit truncation counted as terminal
    for preset, expected in (("paper", True), ("small", False)):
        jobs = mujoco_grid.build_jobs(sweep.parse_args(["--preset", preset, "--results", str(tmp_path)]))
        assert {("--truncation-as-terminal" in argv) for _, argv, _ in jobs} == {expected}, preset
    assert "--truncation-as-terminal" in sweep.__doc__ and "bootstrap through truncation" in sweep.__doc__
    correct = sweep.parse_args(["--preset", "paper", "--no-truncation-as-terminal", "--results", str(tmp_path)])
    assert not any("--truncation-as-terminal" in argv for _, argv, _ in mujoco_grid.build_jobs(correct))


def test_small_preset_argv_is_unchanged_so_earlier_runs_stay_finished(tmp_path):
    (job,) = [j for j in mujoco_grid.build_jobs(sweep.parse_args(["--preset", "small", "--results", str(tmp_path)]))
              if j[0].name == "HalfCheetah-v4__td3-alh-a__seed1"]
    assert job[2] == {"env_id": "HalfCheetah-v4", "variant": "td3-alh-a", "seed": 1, "argv": [
        "--env-id", "HalfCheetah-v4", "--adaptive", "--seed", "1", "--total-timesteps", "15000",
        "--learning-starts", "5000", "--eval-frequency", "2500", "--eval-episodes", "5", "--torch-threads", "1",
        "--checkpoint-frequency", "5000", "--exp-name", "td3-alh-a", "--no-progress", "--no-cuda"]}


def test_tiny_sweep_on_the_local_backend(tmp_path):
    sweep.main([*TINY, "--results", str(tmp_path), "--jobs", "2"])
    assert finished(tmp_path) == ["MultiNormEnv-v0__td3-alh-a__seed1", "MultiNormEnv-v0__td3-plain__seed1"]
    for name in finished(tmp_path):
        lines = (tmp_path / name / "eval.csv").read_text().splitlines()
        assert [line.split(",")[0] for line in lines] == ["step", "200", "400"]



def test_an_unknown_env_id_or_a_missing_dataset_is_one_sentence_before_any_run(tmp_path, monkeypatch):
    started = []
    monkeypatch.setattr(runner, "call_script", lambda *a, **k: started.append(a) or 1)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    with pytest.raises(SystemExit, match=r"^sweep.py: error: unknown environment id 'NoSuchEnv-v9': pick a "
                                         r"registered id such as 'Hopper-v4'"):
        sweep.main([*TINY[:1], "MultiNormEnv-v0", "NoSuchEnv-v9", *TINY[2:], "--results", str(tmp_path / "on")])
    # the namespace is applied before the dataset is looked for
    with pytest.raises(SystemExit, match=r"^sweep.py: error: no Minari dataset 'mine/hopper/medium-v0' in .*"
                                         r"datasets \(present: none\); get it with `minari download"):
        sweep.main(["--preset", "offline-small", "--datasets", "alh-small/hopper/medium-v0", "--namespace", "mine",
                    "--results", str(tmp_path / "off")])
    assert not started and not (tmp_path / "on").exists() and not (tmp_path / "off").exists()


def test_collect_results_keeps_the_eval_file_and_the_normalisation_statistics_of_a_run(tmp_path):
    for name, statistics in (("norm", '{"mean": [1.5], "std": [0.5]}'), ("raw", None)):
        run = tmp_path / name / "runs" / f"MultiNormEnv-v0__td3-plain__1__{name}"
        run.mkdir(parents=True)
        (run / "eval.csv").write_text("step,mean,std\n200,1.0,0.0\n")
        if statistics:
            (run / "obs_normalization.json").write_text(statistics)
        sweep.collect_results(tmp_path / name)
        assert (tmp_path / name / "eval.csv").read_text() == "step,mean,std\n200,1.0,0.0\n"
    assert json.loads((tmp_path / "norm" / "obs_normalization.json").read_text()) == {"mean": [1.5], "std": [0.5]}
    assert not (tmp_path / "raw" / "obs_normalization.json").exists()

def test_skip_finished_and_resume_unfinished_runs(tmp_path):
    opts_results = tmp_path / "grid"
    sweep.main([*TINY, "--variants", "td3-plain", "--results", str(opts_results), "--jobs", "1"])
    done_marker = opts_results / "MultiNormEnv-v0__td3-plain__seed1" / "done.json"
    stamp = done_marker.stat().st_mtime_ns
    # an interrupted run: the same job stopped after its first checkpoint (step 200)
    (job,) = [j for j in mujoco_grid.build_jobs(_opts(opts_results)) if "td3-alh-a" in j[0].name]
    folder, argv, _ = job
    half = [("200" if prev == "--total-timesteps" else a) for prev, a in zip(["", *argv[:-1]], argv, strict=True)]
    folder.mkdir(parents=True)
    subprocess.run([sys.executable, *half, "--runs-dir", str(folder / "runs")], check=True, capture_output=True)
    assert not (folder / "done.json").exists() and len(list(folder.glob("runs/*/checkpoint.pt"))) == 1

    sweep.main([*TINY, "--results", str(opts_results), "--jobs", "2"])
    assert done_marker.stat().st_mtime_ns == stamp  # the finished run was skipped
    assert len(list(folder.glob("runs/*"))) == 1  # resumed in its own run folder, not started afresh
    # done.json says which runs were finished by a resumed invocation (their wall time is partial)
    assert json.loads((folder / "done.json").read_text())["resumed"] is True
    assert json.loads(done_marker.read_text())["resumed"] is False
    # and the resumed run equals an uninterrupted one
    fresh = tmp_path / "fresh"
    sweep.main([*TINY, "--variants", "td3-alh-a", "--results", str(fresh), "--jobs", "1"])
    assert (folder / "eval.csv").read_text() == (fresh / folder.name / "eval.csv").read_text()


def _opts(results):
    import argparse

    values = dict(sweep.PRESETS["small"], envs=["MultiNormEnv-v0"], variants=["td3-plain", "td3-alh-a"], seeds=1,
                  total_timesteps=400, learning_starts=300, eval_frequency=200, eval_episodes=1)
    return argparse.Namespace(**values, results=results, cpus_per_run=1, gpus_per_run=0.0, checkpoint_frequency=200,
                              first_seed=1)


def test_tiny_sweep_on_a_local_ray_instance(tmp_path):
    ray = pytest.importorskip("ray")
    # normal priority for the workers (Ray's default niceness 15 starves them when CI is busy)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _system_config={"worker_niceness": 0})
    try:
        sweep.main([*TINY, "--results", str(tmp_path), "--backend", "ray"])
    finally:
        ray.shutdown()
    assert finished(tmp_path) == ["MultiNormEnv-v0__td3-alh-a__seed1", "MultiNormEnv-v0__td3-plain__seed1"]
    config = json.loads((tmp_path / "MultiNormEnv-v0__td3-alh-a__seed1" / "done.json").read_text())
    assert "--adaptive" in config["argv"]


def write_run(results, env, variant, seed, returns, steps=(100, 200, 300)):
    folder = results / f"{env}__{variant}__seed{seed}"
    folder.mkdir(parents=True)
    lines = ["step,mean,std,return_0"] + [f"{s},{r},0,{r}" for s, r in zip(steps, returns, strict=True)]
    (folder / "eval.csv").write_text("\n".join(lines) + "\n")
    (folder / "done.json").write_text("{}")


@pytest.fixture
def synthetic(tmp_path):
    write_run(tmp_path, "EnvA-v4", "td3-plain", 1, [0, 10, 20])
    write_run(tmp_path, "EnvA-v4", "td3-plain", 2, [0, 20, 10])
    write_run(tmp_path, "EnvA-v4", "td3-alh-g", 1, [5, 30, 40])
    write_run(tmp_path, "EnvA-v4", "td3-alh-g", 2, [5, 50, 20])
    write_run(tmp_path, "EnvB-v4", "td3-plain", 1, [1, 2, 3])
    write_run(tmp_path, "EnvB-v4", "td3-plain", 2, [1, 2, 5])
    write_run(tmp_path, "EnvB-v4", "td3-alh-g", 1, [1, 1, 1])
    write_run(tmp_path, "EnvB-v4", "td3-alh-g", 2, [1, 1, 1])
    return tmp_path


def test_table1_best_point_std_and_normalised_scores_known_by_hand(synthetic):
    t1 = online_report.table1(sweep_curves(synthetic))
    # EnvA: seed means plain [0, 15, 15] -> best 15 (std of [10, 20] = 5); alh-g [5, 40, 30] -> 40 (std 10)
    assert t1["EnvA-v4"]["td3-plain"] == pytest.approx((15, 5, 0))
    assert t1["EnvA-v4"]["td3-alh-g"] == pytest.approx((40, 10, 100))
    # EnvB: plain [1, 2, 4] -> 4 (std of [3, 5] = 1); alh-g [1, 1, 1] -> 1 (std 0)
    assert t1["EnvB-v4"]["td3-plain"] == pytest.approx((4, 1, 100))
    assert t1["EnvB-v4"]["td3-alh-g"] == pytest.approx((1, 0, 0))


def test_final_scores_iqm_and_probability_of_improvement_known_by_hand(synthetic):
    scores = online_report.final_scores(sweep_curves(synthetic))
    # EnvA finals: plain [20, 10] (mean 15), alh-g [40, 20] (mean 30): lo 15, hi 30
    np.testing.assert_allclose(scores["td3-plain"]["EnvA-v4"], [100 / 3, -100 / 3])
    np.testing.assert_allclose(scores["td3-alh-g"]["EnvA-v4"], [500 / 3, 100 / 3])
    # EnvB finals: plain [3, 5] (mean 4), alh-g [1, 1] (mean 1): lo 1, hi 4
    np.testing.assert_allclose(scores["td3-plain"]["EnvB-v4"], [200 / 3, 400 / 3])
    np.testing.assert_allclose(scores["td3-alh-g"]["EnvB-v4"], [0, 0])
    iqm_plain, lo, hi = stats.iqm_with_ci(scores["td3-plain"])
    assert iqm_plain == pytest.approx(50.0)  # middle two of [-33.3, 33.3, 66.7, 133.3]
    assert lo <= iqm_plain <= hi
    assert stats.iqm_with_ci(scores["td3-alh-g"])[0] == pytest.approx(100 / 6)  # middle of [0, 0, 33.3, 166.7]
    # EnvA: 3 wins and 1 tie of 4 pairs = 0.875; EnvB: 0; average 0.4375
    p, lo, hi = stats.improvement_with_ci(scores["td3-alh-g"], scores["td3-plain"])
    assert p == pytest.approx(0.4375) and lo <= p <= hi


def test_table2_percent_of_full_method(tmp_path):
    write_run(tmp_path, "HalfCheetah-v4", "td3-alh-g", 1, [5, 30, 40])
    write_run(tmp_path, "HalfCheetah-v4", "td3-alh-g", 2, [5, 50, 20])  # mean [5, 40, 30]
    write_run(tmp_path, "HalfCheetah-v4", "td3-alh-g-no-detach", 1, [0, 20, 10])
    write_run(tmp_path, "HalfCheetah-v4", "td3-alh-g-no-detach", 2, [0, 20, 30])  # mean [0, 20, 20]
    rows = online_report.table2(sweep_curves(tmp_path), "HalfCheetah-v4", "td3")
    as_dict = {(agg, setting): cells["ALH-G"] for agg, setting, cells in rows}
    assert as_dict[("Max", "our")] == pytest.approx(100)
    assert as_dict[("Max", "no-detach")] == pytest.approx(50)  # 20 / 40
    assert as_dict[("Average", "no-detach")] == pytest.approx(100 * (40 / 3) / 25)


def test_aggregate_command_writes_tables_and_figures(synthetic, tmp_path_factory, capsys):
    out = tmp_path_factory.mktemp("out")
    aggregate.main(["--results", str(synthetic), "--out", str(out)])
    text = (out / "results.md").read_text()
    assert "| EnvA-v4 | 40.00 ± 10.00 | 15.00 ± 5.00 |" in text  # columns sorted: td3-alh-g, td3-plain
    assert "| Avg (normalised) | 50.00 | 50.00 |" in text
    assert "| td3-alh-g > td3-plain | 0.44 |" in text
    assert (out / "curves_td3.png").stat().st_size > 0
    assert text.split("## Where the runs came from\n\n")[1].splitlines()[2] == (
        "| EnvA-v4 | td3-alh-g | 2 | not recorded | – | – |")  # hand-made runs: done.json without provenance
    with pytest.raises(SystemExit):  # a step the runs did not evaluate at: one sentence, nothing written
        aggregate.main(["--results", str(synthetic), "--out", str(out / "at-150"), "--compare-at", "100", "150"])
    assert not (out / "at-150").exists()
    assert "--compare-at 150 is not a step that every finished run evaluated at (those are 100, 200, 300" in (
        capsys.readouterr().err)


def test_per_seed_table_and_comparison_steps(synthetic):
    (synthetic / "EnvA-v4__td3-plain__seed1" / "done.json").write_text(json.dumps({"wall_s": 61.4, "resumed": True}))
    (synthetic / "EnvA-v4__td3-alh-g__seed2" / "done.json").write_text(json.dumps({"wall_s": 90.0, "resumed": False}))
    runs = sweep_curves(synthetic)
    times = online_report.run_times(synthetic)
    lines = online_report.per_seed_lines({"EnvA-v4": runs["EnvA-v4"]}, times, steps=[200, 300])
    assert [line for line in lines if line.startswith("| EnvA")] == [
        "| EnvA-v4 | td3-alh-g | 1 | 30.0 | 40.0 | – |",
        "| EnvA-v4 | td3-alh-g | 2 | 50.0 | 20.0 | 90 |",
        "| EnvA-v4 | td3-plain | 1 | 10.0 | 20.0 | 61 (resumed: last part only) |",
        "| EnvA-v4 | td3-plain | 2 | 20.0 | 10.0 | – |"]
    # by default: the steps nearest to 1/3, 2/3 and all of the budget
    assert "| task | variant | seed | @ 100 | @ 200 | @ 300 | wall (s) |" in online_report.per_seed_lines(runs, {})


def test_the_provenance_table_names_every_part_of_every_run():
    amd = {"commit": "a" * 40, "clean": True, "cpu": "AMD EPYC", "torch": "2.13.0+cpu", "gymnasium": "1.4.0",
           "mujoco": "4.2.0", "numpy": "2.4.6"}
    xeon = {**amd, "commit": "b" * 40, "clean": False, "cpu": "Intel Xeon", "mujoco": "4.1.0"}
    assert provenance.origin({"provenance": xeon, "parts": [amd, xeon], "resumed": True}) == ([amd, xeon], True)
    assert provenance.origin({"provenance": amd, "resumed": True}) == ([amd], True)  # from before parts.json
    assert provenance.origin({"provenance": amd}) == ([amd], False) and provenance.origin({}) == ([], False)
    groups = [(["EnvA-v4", "td3-plain"], [([amd], False), ([amd, xeon], True), ([], False)]),
              (["EnvA-v4", "td3-alh-a"], [([], True)])]
    lines = provenance.provenance_table(["task", "variant"], groups).splitlines()
    assert lines[:4] == [
        "| task | variant | runs | code revision | CPU | torch, gymnasium, mujoco, numpy |",
        "|---|---|---|---|---|---|",
        "| EnvA-v4 | td3-plain | 3 (1 resumed) | aaaaaaa, bbbbbbb (changed tree); 1 not recorded "
        "| AMD EPYC, Intel Xeon | 2.13.0+cpu, 1.4.0, 4.1.0, 2.4.6; 2.13.0+cpu, 1.4.0, 4.2.0, 2.4.6 |",
        "| EnvA-v4 | td3-alh-a | 1 (1 resumed) | not recorded | – | – |"]
    assert lines[-1] == provenance.FOOTNOTE


def test_aggregate_without_results_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no finished runs"):
        aggregate.main(["--results", str(tmp_path)])
    with pytest.raises(SystemExit, match="there is no results folder at .*missing; give the folder"):
        aggregate.main(["--results", str(tmp_path / "missing")])
    with pytest.raises(SystemExit, match="there is no results folder at .*missing"):
        family_h.main(["--results", str(tmp_path / "missing")])


def test_a_run_that_another_command_is_running_is_left_to_it(tmp_path):
    import fcntl


    folder = tmp_path / "MultiNormEnv-v0__td3-plain__seed1"
    with open(tmp_path / f".{folder.name}.lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as the other command's run_one holds it
        assert runner.run_one(folder, ["-c", "raise SystemExit(3)"], {"x": 1}) == (folder, None)
        assert not folder.exists()  # nothing was cleared, started or marked
    assert runner.run_one(folder, ["-c", "pass"], {"x": 1}) == (folder, 0)  # once released, it runs
    assert runner.is_done(folder, {"x": 1})


def test_a_run_whose_results_cannot_be_recorded_fails_at_once_and_is_not_marked_done(tmp_path, capsys):

    def finish(folder):
        raise KeyError("scale_obs.center")

    folder = tmp_path / "MultiNormEnv-v0__td3-plain__seed1"
    assert runner.run_one(folder, ["-c", "pass"], {"x": 1}, finish=finish) == (folder, runner.FINISH_FAILED)
    assert not runner.is_done(folder, {"x": 1})
    assert "finishing the run failed: KeyError" in (folder / "log.txt").read_text()
    assert runner.run_all([(folder, ["-c", "pass"], {"x": 1})], 1, finish=finish) == [folder]
    assert "FAILED (its results could not be recorded" in capsys.readouterr().out


def test_a_run_that_stops_on_a_non_finite_loss_is_a_result_not_a_failure(tmp_path, capsys):

    folder = tmp_path / "MultiNormEnv-v0__sac-raw__seed2"
    # a script that writes stopped.json into its run folder, as plumbing.files.check_finite does, then exits 1
    stop = ("import json, os, sys; run = os.path.join(sys.argv[-1], 'X'); os.makedirs(run); "
            "open(os.path.join(run, 'eval.csv'), 'w').write('step,mean\\n5000,1.0\\n'); "
            "json.dump({'step': 45599, 'loss': 'qf1_loss', 'value': 'inf'}, "
            "open(os.path.join(run, 'stopped.json'), 'w')); sys.exit(1)")
    finished = []
    assert runner.run_one(folder, ["-c", stop], {"x": 1}, finish=finished.append) == (folder, 0)
    assert finished == [folder] and runner.is_done(folder, {"x": 1})
    done = json.loads((folder / "done.json").read_text())
    assert done["stopped"] == {"step": 45599, "loss": "qf1_loss", "value": "inf"}
    runner.report(folder, 0, 1, 1)
    assert "done (stopped at step 45599: qf1_loss became inf)" in capsys.readouterr().out
    # a run that fails without a stop record is still a failure, and is not marked done
    failing = tmp_path / "MultiNormEnv-v0__sac-raw__seed3"
    assert runner.run_one(failing, ["-c", "import sys; sys.exit(1)"], {"x": 1}) == (failing, 1)
    assert not runner.is_done(failing, {"x": 1})


def test_done_json_records_where_the_run_came_from(tmp_path):
    import importlib.metadata
    import subprocess


    folder = tmp_path / "MultiNormEnv-v0__td3-plain__seed1"
    assert runner.run_one(folder, ["-c", "pass"], {"x": 1}) == (folder, 0)
    origin = json.loads((folder / "done.json").read_text())["provenance"]
    head = subprocess.run(["git", "-C", str(runner.ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    assert origin["commit"] == (head.stdout.strip() if head.returncode == 0 else None)
    assert origin["clean"] in (True, False, None) and origin["cpu"]
    for package in ("torch", "gymnasium", "mujoco", "numpy"):
        assert origin[package] == importlib.metadata.version(package)
    # provenance is not part of a run's identity: a run finished on another machine or revision still counts
    done = json.loads((folder / "done.json").read_text())
    (folder / "done.json").write_text(json.dumps({**done, "provenance": {"commit": "0" * 40, "cpu": "other"}}))
    assert runner.is_done(folder, {"x": 1})
    # a copy of the code outside git says so rather than failing
    assert runner.code_revision(tmp_path) == {"commit": None, "clean": None}
