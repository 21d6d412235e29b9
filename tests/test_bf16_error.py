"""benchmarks/bf16_error.py: the hypothesis model's bf16 error against its spread, at a tiny budget; bad flags."""

import importlib.util
import subprocess
import sys

from tests.conftest import ROOT

_spec = importlib.util.spec_from_file_location("bf16_error", ROOT / "benchmarks" / "bf16_error.py")
bf16_error = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bf16_error)


def test_it_prints_spread_error_and_ratio_for_both_tasks(capsys):
    bf16_error.main(["--weak-steps", "2"])
    lines = capsys.readouterr().out.splitlines()
    assert "bf16 arithmetic: " in lines[0]
    rows = [line.split(" | ") for line in lines[3:]]
    assert [row[0] for row in rows] == ["| case study", "| HalfCheetah-v4"]
    for row in rows:
        spread, error, ratio = float(row[2]), float(row[3]), float(row[4].rstrip(" |"))
        assert spread > 0 and error > 0 and abs(ratio - error / spread) < 0.01 * ratio + 0.01


def test_the_spread_and_error_are_of_the_same_batch_and_repeat():
    first = bf16_error.spread_and_error("case study", 1, seed=3)
    assert first == bf16_error.spread_and_error("case study", 1, seed=3)
    assert first != bf16_error.spread_and_error("case study", 1, seed=4)


def test_a_negative_step_count_is_one_sentence():
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bf16_error.py"), "--weak-steps", "-1"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "--weak-steps must be non-negative" in result.stderr
    assert "Traceback" not in result.stderr
