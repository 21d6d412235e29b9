"""The benchmark scripts run and print their tables (tiny sizes; no timing is asserted)."""

import importlib.util
import subprocess
import sys

from tests.conftest import ROOT


def run(*argv):
    result = subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_localization_benchmark_checks_fast_equals_naive():
    out = run("benchmarks/localization_speed.py", "--batch-size", "32", "--mini-batch-size", "16", "--repeats", "2")
    error = float(out.split("max |fast - naive| = ")[1].split()[0])
    assert error < 1e-5
    assert "| speed-up |" in out


def cells(row):
    return [c.strip() for c in row.split("|")[1:-1]]


def test_update_speed_benchmark_prints_every_row_and_the_breakdown():
    variants = ["td3-plain", "td3-alh-a", "ddpg-plain", "ddpg-alh-a"]
    out = run("benchmarks/update_speed.py", "--shapes", "case-study", "--updates", "20", "--repeats", "2",
              "--warmup", "512", "--profile-updates", "10", "--threads", "1", "--variants", *variants)
    rows = [cells(line) for line in out.splitlines() if line.startswith("| case-study |")]
    speed, profiled = rows[:4], rows[4:]
    assert [r[1] for r in speed] == variants
    for r in speed:
        low, high = map(float, r[3].split("-"))
        assert 0 < low <= float(r[2]) <= high  # the median within its range
        assert float(r[5]) > 0 and float(r[6]) > 0  # matrix multiplies recorded and timed alone
    assert [r[4] for r in speed][::2] == ["1.00x", "1.00x"]  # each plain agent against itself
    added, profiled = profiled[:2], profiled[2:]
    assert [r[1] for r in added] == ["td3-alh-a", "ddpg-alh-a"]
    for r in added:  # plain + added = ALH, and the parts and the rest add up to what ALH added
        plain, alh, extra, *parts = map(float, r[2:])
        assert abs(plain + extra - alh) < 0.02 and abs(sum(parts) - extra) < 0.03 and min(parts[:4]) > 0
    assert len(profiled) == 4
    for r in profiled:  # the kinds' shares add up to the whole step and none is negative
        percents = [float(c.rstrip("%")) for c in r[3:]]
        assert min(percents) >= 0 and abs(sum(percents) - 100) <= len(percents) / 2 + 1e-9


def test_update_speed_benchmark_compares_checkouts_and_skips_the_breakdown_on_request():
    out = run("benchmarks/update_speed.py", "--shapes", "case-study", "--updates", "10", "--repeats", "1",
              "--warmup", "512", "--profile-updates", "0", "--threads", "1", "--clock", "cpu",
              "--variants", "td3-plain", "--compare", str(ROOT))
    assert "No breakdown: --profile-updates 0." in out and "Where a training step's time goes" not in out
    (row,) = [cells(line) for line in out.splitlines() if line.startswith("| case-study |") and line.endswith("x |")
              and len(cells(line)) == 5]
    assert row[1] == "td3-plain" and float(row[2]) > 0 and float(row[3]) > 0


def test_update_speed_benchmark_refuses_a_one_step_profile_in_one_sentence():
    result = subprocess.run([sys.executable, "benchmarks/update_speed.py", "--profile-updates", "1"],
                            capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert "--profile-updates must be 0 (no breakdown) or at least 2" in result.stderr


def test_compile_benchmark_compares_with_eager():
    out = run("benchmarks/compile_speed.py", "--shapes", "case-study", "--updates", "5")
    (row,) = [line for line in out.splitlines() if line.startswith("| case-study |")]
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert float(cells[1]) > 0 and float(cells[2]) > 0 and cells[3].endswith("x")
    assert float(cells[5]) < 1e-3  # the same update: the weights stay close


def test_same_numbers_tells_identical_runs_from_different_ones(tmp_path):
    """benchmarks/same_numbers.py's comparison, on runs of this checkout: one seed twice, then another seed."""
    spec = importlib.util.spec_from_file_location("same_numbers", ROOT / "benchmarks" / "same_numbers.py")
    same_numbers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(same_numbers)

    (name, script, flags), *_ = same_numbers.runs(["td3_alh"])
    flags = [*flags, "--total-timesteps", "350", "--eval-frequency", "350"]
    other_seed = [*flags, "--seed", "4"]
    for folder, run_flags in (("a", flags), ("b", flags), ("c", other_seed)):
        same_numbers.run_all(ROOT, tmp_path / folder, [(name, script, run_flags)], tmp_path)
    assert same_numbers.differences(tmp_path / "a" / name, tmp_path / "b" / name) == []
    diffs = same_numbers.differences(tmp_path / "a" / name, tmp_path / "c" / name)
    assert "eval.csv" in diffs and any(d.startswith("model file: actor") for d in diffs)
    assert "flag seed: 3 and 4" in diffs


def test_script_density_measures_each_script_beside_its_reference(tmp_path):
    """benchmarks/script_density.py: characters, lines and lines over 100 characters of each script and of the
    reference it takes its shape from (here stand-in references, each a tenth of the script's size)."""
    spec = importlib.util.spec_from_file_location("script_density", ROOT / "benchmarks" / "script_density.py")
    density = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(density)
    assert density.measures("ab\n" + "x" * 101 + "\n") == (105, 2, 1)
    for script, (repo, path) in density.REFERENCES.items():
        text = (ROOT / "cleanrl_alh" / f"{script}.py").read_text()
        (tmp_path / repo / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / repo / path).write_text(text[: len(text) // 10])
    rows = density.table({"cleanrl": tmp_path / "cleanrl", "corl": tmp_path / "corl"}).splitlines()[2:]
    assert [row.split("|")[1].strip() for row in rows] == [f"{s}.py" for s in density.REFERENCES]
    assert all(9.9 < float(row.split("|")[-2]) < 10.1 for row in rows)
