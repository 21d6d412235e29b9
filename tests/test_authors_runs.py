"""The authors' published runs (experiments/reference/authors): the loader's structures, the paper's printed
Tables 1 to 4 rebuilt from them by our own aggregation code, and the side-by-side tables on hand-made inputs."""

import numpy as np
import pytest

from experiments import aggregate, authors_tables
from experiments.mujoco import report as online_report
from experiments.offline import grid as offline_grid
from experiments.offline import report as offline_report
from experiments.shared import authors_runs, grids
from tests.conftest import ROOT

# The paper's Table 1 as printed: task -> (ALH-a, ALH-g, TD3, MBPO, DDPG, PPO), each (mean, std).
PAPER_TABLE1 = {
    "HalfCheetah-v3": [(7924.09, 636.61), (8508.09, 610.20), (7563.45, 996.14), (6942.36, 1108.77), (6564.98, 517.34),
                       (412.87, 131.65)],
    "Hopper-v3": [(3431.29, 162.91), (3439.50, 145.63), (3273.77, 285.26), (2951.81, 734.71), (2657.49, 685.31),
                  (2463.91, 741.83)],
    "Walker2d-v3": [(4072.41, 827.26), (4225.65, 382.86), (3612.88, 860.95), (1774.64, 1117.82), (2698.40, 680.68),
                    (888.80, 237.93)],
    "Ant-v3": [(5395.55, 353.28), (5179.31, 606.92), (4884.83, 675.88), (1962.42, 797.76), (1248.39, 631.99),
               (22.49, 40.47)],
    "Humanoid-v3": [(5086.73, 212.45), (5036.58, 253.53), (5031.64, 182.01), (475.70, 156.08), (352.75, 95.58),
                    (424.07, 14.09)],
    "Reacher-v2": [(-5.94, 0.53), (-5.79, 0.76), (-6.06, 0.63), (-27.51, 24.71), (-8.55, 0.68), (-5.17, 0.37)],
    "InvertedDoublePendulum-v2": [(9358.61, 2.57), (9359.61, 0.19), (7492.54, 3732.47), (9359.84, 0.14),
                                  (9358.38, 1.87), (9094.67, 402.77)],
    "InvertedPendulum-v2": [(1000.00, 0.00)] * 6,
}
PAPER_TABLE1_AVERAGES = [85.46, 86.50, 67.27, 36.99, 44.70, 23.40]
# Table 2 as printed: (aggregate, setting) -> (ALH-g, ALH-a) percent.
PAPER_TABLE2 = {("Max", "no-detach"): (88.94, 95.49), ("Max", "no-localization"): (85.00, 96.10),
                ("Max", "no-adaptation"): (85.42, 87.67), ("Average", "no-detach"): (91.71, 95.26),
                ("Average", "no-localization"): (88.51, 95.53), ("Average", "no-adaptation"): (88.49, 88.43)}
# Table 3 as printed: dataset -> (ALH+BC, ALH, TD3+BC, BC), each (mean, std).
PAPER_TABLE3 = {
    "halfcheetah-random": [(17.30, 0.07), (35.85, 0.14), (14.88, 0.02), (2.26, 0.00)],
    "hopper-random": [(9.88, 0.02), (34.51, 0.14), (32.30, 0.00), (8.05, 0.45)],
    "walker2d-random": [(7.40, 0.16), (20.27, 0.11), (21.95, 0.00), (5.75, 0.39)],
    "halfcheetah-medium": [(49.96, 0.47), (47.91, 2.30), (48.81, 0.30), (43.09, 0.26)],
    "hopper-medium": [(66.88, 1.41), (1.78, 0.00), (74.77, 4.09), (63.58, 2.25)],
    "walker2d-medium": [(86.84, 0.34), (1.55, 0.24), (85.68, 0.95), (77.80, 1.27)],
    "halfcheetah-expert": [(98.90, 0.34), (3.75, 0.15), (97.81, 0.36), (93.81, 0.24)],
    "hopper-expert": [(112.95, 0.37), (1.59, 0.00), (112.46, 0.04), (112.61, 0.18)],
    "walker2d-expert": [(111.21, 0.09), (1.87, 0.28), (110.99, 0.05), (109.36, 0.10)],
    "halfcheetah-medium-expert": [(96.12, 0.27), (10.53, 1.19), (96.55, 0.40), (74.53, 4.47)],
    "hopper-medium-expert": [(112.74, 0.18), (1.68, 0.00), (112.26, 0.23), (89.40, 8.10)],
    "walker2d-medium-expert": [(111.29, 0.07), (0.21, 0.00), (111.32, 0.13), (109.45, 0.16)],
    "halfcheetah-medium-replay": [(46.55, 0.23), (49.55, 3.56), (45.46, 0.42), (38.51, 0.81)],
    "hopper-medium-replay": [(100.78, 2.08), (99.90, 0.15), (99.12, 1.00), (78.88, 6.56)],
    "walker2d-medium-replay": [(90.64, 1.05), (76.26, 3.89), (87.60, 0.50), (54.77, 3.14)],
}
PAPER_TABLE3_AVG_ALL = (74.63, 25.81, 76.80, 64.12)
OFFLINE_COLUMNS = ["alh-bc", "alh", "td3-bc", "bc"]
HALF_CENT = 0.005 + 1e-9  # the paper prints two decimals


@pytest.fixture(scope="module")
def mujoco():
    return authors_runs.mujoco_runs()


@pytest.fixture(scope="module")
def offline():
    return offline_report.as_datasets(authors_runs.offline_runs())


def test_mujoco_loader_gives_ten_seeds_to_1m_steps_under_our_variant_names(mujoco):
    assert set(authors_tables.PAPER_TASKS) <= set(mujoco)
    assert set(mujoco["HalfCheetah-v3"]) == {"td3-plain", "td3-alh-g", "td3-alh-a", "ddpg-plain", "ddpg-alh-g",
                                             "ddpg-alh-a", "ppo", "mbpo", *[f"td3-alh-{m}-no-{a}" for m in "ga"
                                                                            for a in grids.ABLATIONS]}
    seeds = mujoco["Hopper-v3"]["td3-alh-g"]
    assert sorted(seeds) == list(range(10))
    steps, returns = seeds[0]
    assert steps[0] == 0 and steps[-1] == 1_000_000 and np.all(np.diff(steps) == 5000) and len(returns) == 201
    # MBPO's truncated-observation runs stand in the Ant and Humanoid rows, stopped at 1M like every table
    assert "mbpo" in mujoco["Ant-v3"] and "AntTruncatedObs-v3" not in mujoco
    assert max(s[-1] for s, _ in mujoco["HalfCheetah-v3"]["mbpo"].values()) == 1_000_000
    assert authors_runs.mujoco_runs(max_step=2_000_000)["HalfCheetah-v3"]["mbpo"][0][0][-1] == 1_520_000
    assert authors_runs.task("HalfCheetah-v4") == authors_runs.task("HalfCheetah-v3") == "HalfCheetah"


def test_offline_loader_names_datasets_and_methods_as_ours(offline):
    assert len(offline) == 15 and all(d.startswith("d4rl/") and d.endswith("-v2") for d in offline)
    assert offline_grid.dataset_env("d4rl/hopper/medium-replay-v2") == "hopper"
    halfcheetah = offline["d4rl/halfcheetah/medium-v2"]
    assert set(halfcheetah) == {"alh-bc", "alh", "td3-bc", "bc", *[f"{b}-no-{a}" for b in ("alh-bc", "alh")
                                                                   for a in grids.ABLATIONS]}
    assert set(offline["d4rl/hopper/medium-v2"]) == {"alh-bc", "alh", "td3-bc", "bc"}
    steps, scores = halfcheetah["alh-bc"][4]
    assert len(halfcheetah["alh-bc"]) == 5 and steps[-1] == 1_000_000 and len(scores) == 201
    assert authors_runs.offline_method("alh+bc-no-detach") == "alh-bc-no-detach"
    assert authors_runs.offline_dataset_id("walker2d-medium-expert-v2") == "d4rl/walker2d/medium-expert-v2"


def test_case_study_loader_builds_plot_case_study_runs():
    runs = authors_runs.case_study_runs()
    assert set(runs) == {(a, s) for a in ("td3", "alh-g", "alh-a") for s in ("non-bias", "bias")}
    run = runs[("alh-a", "non-bias")][3]
    assert [r["seed"] for r in runs[("alh-a", "non-bias")]] == list(range(10))
    assert run["steps"][0] == 0 and run["steps"][-1] == 2_000_000 and len(run["steps"]) == 401
    assert set(run["near"]) == set(run["steps"].tolist()) and all(0 <= f <= 1 for f in run["near"].values())
    assert sorted(run["values"]) == [25_000, 50_000, 75_000, 100_000, 200_000, 1_000_000, 2_000_000]
    assert run["values"][50_000].shape == run["value_grid"].shape == (603,)
    # the peak column of their files is where their stored curve is largest
    assert run["value_peak"][50_000] == run["value_grid"][np.argmax(run["values"][50_000])]
    assert not np.isnan(run["returns"]).any() and run["states"] is None and run["wall_s"] is None


def test_table1_cells_are_the_papers(mujoco):
    t1 = online_report.table1({env: {v: mujoco[env][v] for v in authors_tables.PAPER_TABLE1}
                               for env in authors_tables.PAPER_TASKS})
    for env, cells in PAPER_TABLE1.items():
        for variant, (mean, std) in zip(authors_tables.PAPER_TABLE1, cells, strict=True):
            assert t1[env][variant][:2] == pytest.approx((mean, std), abs=HALF_CENT), (env, variant)
    averages = [np.mean([t1[env][v][2] for env in t1]) for v in authors_tables.PAPER_TABLE1]
    # InvertedPendulum (every policy at 1000) counts 0, as in the paper; without that the averages would be
    # 12.5 higher. The printed averages are still 0.00 to 0.02 below what the files give (listed in the README).
    assert averages == pytest.approx(PAPER_TABLE1_AVERAGES, abs=0.025)
    assert averages[3] == pytest.approx(36.99, abs=HALF_CENT)


def test_table2_cells_are_the_papers(mujoco):
    rows = {(agg, setting): cells for agg, setting, cells in online_report.table2(mujoco, "HalfCheetah-v3", "td3")}
    for key, (alh_g, alh_a) in PAPER_TABLE2.items():
        assert (rows[key]["ALH-G"], rows[key]["ALH-A"]) == pytest.approx((alh_g, alh_a), abs=HALF_CENT), key


def test_table3_cells_and_average_are_the_papers(offline):
    t3 = offline_report.table3(offline)
    for name, cells in PAPER_TABLE3.items():
        env, quality = name.split("-", 1)
        for method, cell in zip(OFFLINE_COLUMNS, cells, strict=True):
            assert t3[f"d4rl/{env}/{quality}-v2"][method] == pytest.approx(cell, abs=HALF_CENT), (name, method)
    averages = dict(offline_report.table3_averages(t3, OFFLINE_COLUMNS))["Avg all"]
    assert [averages[m] for m in OFFLINE_COLUMNS] == pytest.approx(PAPER_TABLE3_AVG_ALL, abs=HALF_CENT)


def test_table4_average_row_is_the_papers_and_its_max_row_is_what_the_readme_lists(offline):
    for base, column in (("alh-bc", 0), ("alh", 1)):
        t4 = offline_report.table4(offline, base)[offline_report.ALL_DATASETS]
        for (agg, setting), printed in authors_tables.PAPER_TABLE4.items():
            if agg == "Average":
                assert t4[(agg, setting)] == pytest.approx(printed[column], abs=HALF_CENT), (base, setting)
    # The printed Max row (36.92, 99.43, 101.43 / 2.56, 114.78, 100.63) is not what the files give with the
    # definition that reproduces the Average row: the README lists these numbers beside the printed ones.
    files = {base: offline_report.table4(offline, base)[offline_report.ALL_DATASETS] for base in ("alh-bc", "alh")}
    assert [files["alh-bc"][("Max", f"no-{a}")] for a in grids.ABLATIONS] == pytest.approx(
        [41.60, 99.37, 99.05], abs=HALF_CENT)
    assert [files["alh"][("Max", f"no-{a}")] for a in grids.ABLATIONS] == pytest.approx(
        [8.95, 93.06, 99.28], abs=HALF_CENT)


def test_authors_command_prints_and_writes_every_table(capsys, tmp_path):
    page = tmp_path / "page.md"
    aggregate.main(["--authors", "--out", str(page)])
    text = page.read_text()
    assert capsys.readouterr().out == text + "\n"  # the page is what the command prints
    for heading in ("Table 1: TD3 with ALH", "Table 1, DDPG with ALH", "Table 2: ablations of td3 on HalfCheetah-v3",
                    "Table 3: best seed-averaged D4RL-normalised score", "Table 4: ablations of ALH+BC",
                    "Table 4: ablations of ALH,", "Table 4: the authors' files against the printed table"):
        assert f"## {heading}" in text, heading
    assert "| Hopper-v3 | 3431.29 ± 162.91 | 3439.50 ± 145.63 | 3273.77 ± 285.26 |" in text
    assert "| Avg all | 74.63 | 25.81 | 76.80 | 64.12 |" in text


def test_the_committed_page_is_what_the_authors_command_writes():
    name = authors_tables.AUTHORS_PAGE
    page = (ROOT / name).read_text()
    assert page == authors_tables.authors_report(), (
        f"{name} is stale: python -m experiments.aggregate --authors --out {name}")
    for cell in ("| HalfCheetah-v3 | 7924.09 ± 636.61 | 8508.09 ± 610.20 |",  # Table 1, the paper's ALH-a and ALH-g
                 "| Hopper-v3 | 3431.29 ± 162.91 | 3439.50 ± 145.63 |",
                 "| Avg all | 74.63 | 25.81 | 76.80 | 64.12 |",  # Table 3's Avg All
                 "| Average | no detach | 30.98% | 30.98% | -5.92% | -5.92% |"):  # Table 4, files and printed
        assert cell in page, cell
    # the header says where the data come from and how to regenerate the page
    assert "(../experiments/reference/authors/README.md)" in page
    assert f"`python -m experiments.aggregate --authors --out {authors_tables.AUTHORS_PAGE}`" in page


def seeds(*curves, steps=(0, 50, 100)):
    return {i: (np.array(steps), np.array(c, dtype=float)) for i, c in enumerate(curves)}


def test_comparison_steps_are_fractions_of_our_budget_that_both_evaluated():
    ours = {"td3-plain": seeds([0, 1, 2, 3], steps=(25, 50, 75, 100))}
    theirs = {"td3-plain": seeds([0, 1, 2, 3, 4], steps=(0, 25, 50, 100, 150))}
    # shared steps 25, 50, 100 (75 is not theirs): 1/3, 2/3 and all of 100 are nearest 25, 50 and 100
    assert online_report.comparison_steps(ours, theirs) == [25, 50, 100]
    assert online_report.comparison_steps(ours, {"td3-plain": seeds([0, 1], steps=(0, 500))}) == []


def test_side_by_side_online_table_on_hand_made_runs():
    runs = {"EnvA-v4": {"td3-plain": seeds([0, 10, 20], [0, 20, 40]), "td3-alh-a": seeds([0, 30, 60], [0, 50, 80])}}
    authors = {"EnvA-v3": {"td3-plain": seeds([0, 5, 10], [0, 5, 10], [0, 5, 10]),
                           "td3-alh-a": seeds([0, 5, 10], [0, 5, 10], [0, 5, 30]), "ppo": seeds([0, 0, 0])}}
    lines = online_report.authors_comparison_lines(runs, authors)
    rows = [line for line in lines if line.startswith("| EnvA")]
    # shared steps 50 and 100 (1/3 and 2/3 of 100 are both nearest 50); at 100: ours plain [20, 40], alh-a [60, 80]
    # ours: 40 +- t(0.975, df 2) sqrt(200/2 + 200/2) = 40 +- 60.85; of the 6 splits of 20, 40, 60, 80 two are as
    # extreme. Theirs: 30 in either group of three gives the observed |difference|, so every split does.
    assert rows[-2] == ("| EnvA-v4 | td3-alh-a | 100 | 70.0 ± 10.0 (2) | 16.7 ± 9.4 (3) "
                        "| +40.0 [-20.8, 100.8], p 0.333 | +6.7 [-22.0, 35.4], p 1.000 |")
    assert rows[-1] == "| EnvA-v4 | td3-plain | 100 | 30.0 ± 10.0 (2) | 10.0 ± 0.0 (3) | – | – |"
    assert "EnvA-v4 beside their EnvA-v3" in lines[-1]
    assert online_report.authors_comparison_lines({"Other-v4": runs["EnvA-v4"]}, authors) == []
    # variants they did not run (SAC's sweep): our cells and differences, '–' for theirs
    sac = {"sac-plain": seeds([0, 10, 20], [0, 20, 40]), "sac-alh-a": seeds([0, 30, 60], [0, 50, 80])}
    rows = [line for line in online_report.authors_comparison_lines({"EnvA-v4": sac}, authors) if line.startswith("| ")]
    assert rows[-1] == "| EnvA-v4 | sac-plain | 100 | 30.0 ± 10.0 (2) | – | – | – |"
    assert rows[-2].startswith("| EnvA-v4 | sac-alh-a | 100 | 70.0 ± 10.0 (2) | – | +40.0 [")
    assert rows[-2].endswith("p 0.333 | – |")
    # a step given by --compare-at that they did not evaluate: our cells, '–' for theirs
    ours = {"td3-plain": seeds([0, 5, 10, 20], [0, 5, 20, 40], steps=(0, 25, 50, 100)),
            "td3-alh-a": seeds([0, 5, 30, 60], [0, 5, 50, 80], steps=(0, 25, 50, 100))}
    rows = [line for line in online_report.authors_comparison_lines({"EnvA-v4": ours}, authors, [25])
            if line.startswith("| ")]
    assert rows[-2:] == ["| EnvA-v4 | td3-alh-a | 25 | 5.0 ± 0.0 (2) | – | +0.0 [0.0, 0.0], p 1.000 | – |",
                         "| EnvA-v4 | td3-plain | 25 | 5.0 ± 0.0 (2) | – | – | – |"]


def test_side_by_side_offline_table_on_hand_made_runs():
    runs = {"alh-small/hopper/medium-v0": {"td3-bc": seeds([0, 10, 20], [0, 30, 20])}}
    authors = {"d4rl/hopper/medium-v2": {"td3-bc": seeds([0, 40, 90, 70], [0, 60, 70, 90], steps=(0, 50, 100, 150))},
               "d4rl/hopper/random-v2": {"td3-bc": seeds([1, 1, 1, 1], steps=(0, 50, 100, 150))}}
    lines = offline_report.offline_authors_lines(runs, authors)
    # ours: mean curve [0, 20, 20], best first at 50 ([10, 30]); theirs: [0, 50, 80, 80], best at 100 ([90, 70])
    assert ("| alh-small/hopper/medium-v0 | TD3+BC | 20.00 ± 10.00 | d4rl/hopper/medium-v2 | 80.00 ± 10.00 "
            "| 80.00 ± 10.00 (step 100) |") in lines
    assert any("Their datasets are D4RL's -v2" in line for line in lines)
    assert offline_grid.authors_dataset("alh-small/walker2d/medium-v0", authors) is None
