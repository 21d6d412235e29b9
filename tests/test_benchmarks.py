"""The benchmark scripts run and print their tables (tiny sizes; no timing is asserted)."""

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


def test_update_speed_benchmark_prints_every_row():
    out = run("benchmarks/update_speed.py", "--env-id", "MultiNormEnv-v0", "--updates", "20", "--warmup", "256",
              "--threads", "1", "--variants", "td3-plain", "td3-alh-a", "ddpg-plain", "ddpg-alh-a")
    rows = [line for line in out.splitlines() if line.startswith("| td3-") or line.startswith("| ddpg-")]
    assert [r.split("|")[1].strip() for r in rows] == ["td3-plain", "td3-alh-a", "ddpg-plain", "ddpg-alh-a"]
    assert all(float(r.split("|")[6]) > 0 for r in rows)  # a fraction of the GEMM bound was measured
