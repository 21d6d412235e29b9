"""experiments/case_study/account.py on hand-made run folders: family W with its Holm-adjusted p, test C on the fresh
seeds, the arriving seeds two arms share, and the hypothesis measures' table and figure."""

import json

import pytest
from scipy import stats

from experiments.case_study import account
from tests.test_case_study import write_fake_run

ARRIVES, STAYS = [10, 10, 10, 10], [0, 0, 0, 0]  # near-480 counts of 10 at each evaluation


def fake_arm(root, folder, agent, arriving_seeds, seeds=range(1, 5)):
    for seed in seeds:
        write_fake_run(root / folder, agent, "non-bias", seed, ARRIVES if seed in arriving_seeds else STAYS, 1.0)


def test_family_w_test_c_and_shared_seeds(tmp_path, capsys):
    root = tmp_path / "results"
    fake_arm(root, "case_study_raw_rerun", "td3", set())
    fake_arm(root, "case_study_raw_rerun", "alh-g", {1, 2})
    fake_arm(root, "case_study_width", "td3-constant-h", {1, 2, 3, 4})
    fake_arm(root, "case_study_confirm", "alh-a-scaled-m-raw", {31, 32, 33}, seeds=range(31, 35))
    fake_arm(root, "case_study_confirm", "td3-scaled", {31}, seeds=range(31, 35))
    fake_arm(root, "case_study_input_scale", "td3-scaled", {1, 2})
    account.main(["--results-root", str(root), "--out", str(tmp_path / "out")])
    page = (tmp_path / "out" / "account.md").read_text()
    # W2 (constant h against TD3: 4/4 against 0/4) and W3 (ALH-g against constant h: 2/4 against 4/4) have both arms
    p2 = stats.fisher_exact([[4, 0], [0, 4]]).pvalue
    p3 = stats.fisher_exact([[2, 2], [4, 0]]).pvalue
    assert "| TD3, constant h | TD3 | a constant extra input, and the width | 4/4 " in page
    assert f"| {p2:.3f} | {min(1, 2 * p2):.3f} |" in page and f"| {p3:.3f} | {max(min(1, 2 * p2), p3):.3f} |" in page
    assert "2 of the 6 comparisons of family W" in page
    # test C on seeds 31-34: 3/4 against 1/4, one-sided; the pooled row adds the committed seeds 1-4 of scaled TD3
    p_c = stats.fisher_exact([[3, 1], [1, 3]], alternative="greater").pvalue
    assert "| 31-34 (test C) | ALH-a scaled, M raw | 3/4 " in page and f"one-sided {p_c:.3f} |" in page
    assert "| all (description) | ALH-a scaled, M raw | 3/4 " in page and "| 3/8 [" in page
    assert "| TD3 | ALH-g | 4 | 0 | 2 | 0 |" in page and "| ALH-g | TD3, constant h | 4 | 2 | 4 | 2 |" in page
    assert "No run with hypothesis measures has finished yet." in page
    assert not (tmp_path / "out" / "hypothesis_measures.png").exists()


def test_measures_table_and_figure(tmp_path):
    root = tmp_path / "results"
    fake_arm(root, "case_study_measures", "alh-g", set(), seeds=range(1, 4))
    for seed, share in zip(range(1, 4), (0.9, 0.95, 1.0), strict=True):
        measures = {name: 0.5 for name in account.SHOWN} | {"saturated_share": share}
        if seed == 1:  # written before the h'-after-its-first-step measures existed
            measures = {name: x for name, x in measures.items() if not name.startswith("adaptive_later")}
            measures["h0_norm"] = 0.1
        (root / "case_study_measures" / f"alh-g__non-bias__seed{seed}" / "hypothesis_measures.json").write_text(
            json.dumps(measures))
    account.main(["--results-root", str(root), "--out", str(tmp_path / "out")])
    page = (tmp_path / "out" / "account.md").read_text()
    assert "| measure | ALH-g (seeds 1-10), n = 3 |" in page
    assert "| M's first layer: share of (unit, tuple) saturated | 0.95 [0.9, 1] |" in page
    assert "| h_0: norm | 0.5 [0.1, 0.5] |" in page
    assert "| h' after its first step (h_0 left): rms distance to mean | 0.5 [0.5, 0.5] (n = 2) |" in page
    assert "| unit embeddings: 1 - norm of their mean (0: all equal) | 0.5 [0.5, 0.5] |" in page
    assert (tmp_path / "out" / "hypothesis_measures.png").stat().st_size > 1000
    account.main(["--results-root", str(root), "--out", str(tmp_path / "only"), "--parts", "measures"])
    assert (tmp_path / "only" / "account.md").read_text().startswith("## What the hypothesis carries")


def test_a_results_root_that_is_not_there_is_one_sentence(tmp_path, capsys):
    with pytest.raises(SystemExit):
        account.main(["--results-root", str(tmp_path / "missing"), "--out", str(tmp_path / "out")])
    assert "there is no folder at" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_test_d_and_family_b_with_their_sides_and_holm(tmp_path):
    root = tmp_path / "results"
    fresh = range(31, 35)
    fake_arm(root, "case_study_test_d", "td3-constant-h-scaled", {31, 32, 33}, seeds=fresh)
    fake_arm(root, "case_study_confirm", "td3-scaled", {31}, seeds=fresh)
    fake_arm(root, "case_study_confirm", "alh-a-scaled-m-raw", {31, 32, 33, 34}, seeds=fresh)
    fake_arm(root, "case_study_raw_rerun", "td3", set())
    fake_arm(root, "case_study_width", "td3-constant-h", {1, 2})
    fake_arm(root, "case_study_bias_controls", "td3-start-only", {1, 2, 3, 4})
    account.main(["--results-root", str(root), "--parts", "d", "b", "--out", str(tmp_path / "out")])
    page = (tmp_path / "out" / "account.md").read_text()
    # D1: 3/4 against 1/4, one-sided; D2: 3/4 against 4/4, two-sided; Holm over the two
    d1 = stats.fisher_exact([[3, 1], [1, 3]], alternative="greater").pvalue
    d2 = stats.fisher_exact([[3, 1], [4, 0]]).pvalue
    holm = sorted([(d1, 2 * d1), (d2, 2 * d2)])
    holm_d = {holm[0][0]: min(1, holm[0][1]), holm[1][0]: min(1, max(holm[0][1], holm[1][0]))}
    assert ("| TD3, constant h, scaled | TD3 scaled | a constant extra input, and the width (scaled networks) "
            "| 31-34 | 3/4 ") in page
    assert f"| one-sided | {d1:.3f} | {holm_d[d1]:.3f} |" in page
    assert f"| two-sided | {d2:.3f} | {holm_d[d2]:.3f} |" in page
    assert "2 of the 2 comparisons of family D" in page
    # family B: only start-only has runs (B1: 4/4 against 0/4, B2: 4/4 against 2/4), Holm over those two
    b1, b2 = stats.fisher_exact([[4, 0], [0, 4]]).pvalue, stats.fisher_exact([[4, 0], [2, 2]]).pvalue
    assert "| TD3, start-only | TD3 | " in page and "| 1-4 | 4/4 " in page
    assert f"| two-sided | {b1:.3f} | {min(1, 2 * b1):.3f} |" in page
    assert f"| two-sided | {b2:.3f} | {max(min(1, 2 * b1), b2):.3f} |" in page
    assert "2 of the 4 comparisons of family B" in page and "No comparison of family BS has runs" in page
