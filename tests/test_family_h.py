"""experiments/mujoco/family_h.py on hand-made sweep runs: the differences, the exact permutation p and Holm over the
comparisons made, in family H and in family R; the means beside the authors' runs."""

import json

from experiments.mujoco import family_h


def fake_sweep_run(results, variant, seed, value):
    folder = results / f"HalfCheetah-v4__{variant}__seed{seed}"
    folder.mkdir(parents=True)
    (folder / "eval.csv").write_text(f"step,mean,std\n100000,{value},0\n150000,{value + 10},0\n")
    (folder / "done.json").write_text(json.dumps({"variant": variant, "seed": seed}))


def test_family_h_on_two_arms(tmp_path, capsys):
    for seed, (norm, raw) in enumerate([(4.0, 1.0), (5.0, 2.0), (6.0, 3.0)], start=1):
        fake_sweep_run(tmp_path, "td3-plain-norm", seed, norm)
        fake_sweep_run(tmp_path, "td3-plain", seed, raw)
    family_h.main(["--results", str(tmp_path)])
    lines = capsys.readouterr().out.splitlines()
    # H-a at both steps: +3 exactly; 3 against 3 seeds, every one above: the smallest p, 2/20; Holm over 2: 0.2
    assert lines[2].startswith("| H-a | 100k | TD3 norm (3) | TD3 (3) | standardised inputs, or raw | +3.0 [")
    assert lines[2].endswith("| 0.1 | 0.2 |") and lines[3].startswith("| H-a | 150k |")
    assert lines[3].endswith("| 0.1 | 0.2 |") and lines[5].startswith("2 of the 10 comparisons of family H")
    # family R needs ALH-a; the means beside the authors' HalfCheetah-v3 runs (no TD3 norm among theirs)
    assert lines[7] == "No comparison of family R has runs of both its arms yet."
    assert lines[11] == "| 100k | TD3 | 2.0 ± 0.8 (3) | 3689.6 ± 333.7 (10) |"
    assert lines[12] == "| 100k | TD3 norm | 5.0 ± 0.8 (3) | – |"
    assert lines[14] == "| 150k | TD3 norm | 15.0 ± 0.8 (3) | – |"


def test_family_r_is_raw_alh_a_against_raw_td3_read_afterwards(tmp_path, capsys):
    for seed, (alh, raw) in enumerate([(4.0, 1.0), (5.0, 2.0), (6.0, 3.0)], start=1):
        fake_sweep_run(tmp_path, "td3-alh-a", seed, alh)
        fake_sweep_run(tmp_path, "td3-plain", seed, raw)
    family_h.main(["--results", str(tmp_path)])
    out = capsys.readouterr().out
    parts = out.split("\n\n")
    assert parts[0] == "No comparison of family H has runs of both its arms yet."
    family_r = parts[1].splitlines()
    assert family_r[2].startswith(
        "| R | 100k | ALH-a (3) | TD3 (3) | a hypothesis from M, or none (raw inputs both) | +3.0 [")
    assert family_r[2].endswith("| 0.1 | 0.2 |") and family_r[3].startswith("| R | 150k |") and len(family_r) == 4
    assert parts[2].startswith("2 of the 2 comparisons of family R, read afterwards")


def test_no_arms_yet(tmp_path, capsys):
    family_h.main(["--results", str(tmp_path)])
    assert capsys.readouterr().out == "No comparison of family H has runs of both its arms yet.\n"
