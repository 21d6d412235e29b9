"""A run whose runner is killed outright: its training process dies with the runner and holds the run's lock until
then; and a Ray sweep survives a lost worker: the Ray worker of a running run is killed once the run has written a
checkpoint, Ray runs the task again, the run resumes from its checkpoint, and the grid finishes with every run done
once and the same evaluations as a run that was never interrupted."""

import fcntl
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from experiments import sweep
from experiments.shared import runner

# 1200 updates after the first checkpoint (step 300): time enough to kill the worker while the run goes on
GRID = ["--envs", "MultiNormEnv-v0", "--variants", "td3-plain", "td3-alh-a", "--seeds", "1",
        "--total-timesteps", "1500", "--learning-starts", "300", "--eval-frequency", "300", "--eval-episodes", "1",
        "--checkpoint-frequency", "300"]
RUNS = ["MultiNormEnv-v0__td3-alh-a__seed1", "MultiNormEnv-v0__td3-plain__seed1"]
VICTIM = RUNS[0]


def processes() -> dict[int, tuple[int, str, str]]:
    """{pid: (parent pid, state, command line)} of every process this user can see."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:  # ended meanwhile
                continue
            state, parent = stat[stat.rindex(")") + 2:].split()[:2]  # the command name may hold spaces
            found[int(entry.name)] = (int(parent), state, cmdline)
    return found


def alive(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie, dead but not yet reaped, does not)."""
    info = processes().get(pid)
    return info is not None and info[1] != "Z"


def wait_for(condition, seconds: float = 30):
    """Poll ``condition()`` until it holds or ``seconds`` pass; returns its last value."""
    deadline = time.monotonic() + seconds
    while not (value := condition()) and time.monotonic() < deadline:
        time.sleep(0.02)
    return value


class WorkerKiller(threading.Thread):
    """Waits for the run in ``folder`` to write its first checkpoint, then SIGKILLs the Ray worker that runs it (the
    parent of its training process) and watches whether the training process dies too."""

    def __init__(self, folder: Path):
        super().__init__(daemon=True)
        self.folder, self.error = folder, None
        self.worker = self.training = self.done_at_kill = self.orphan_lived_s = None

    def run(self):
        try:
            if not wait_for(lambda: list(self.folder.glob("runs/*/checkpoint.pt")), 120):
                raise TimeoutError(f"no checkpoint in {self.folder} after 120 s")
            marker = f"--runs-dir {self.folder / 'runs'}"
            (self.training,) = [pid for pid, (_, state, cmdline) in processes().items()
                                if marker in cmdline and state != "Z"]
            self.worker = processes()[self.training][0]
            self.done_at_kill = (self.folder / "done.json").exists()
            killed = time.monotonic()
            os.kill(self.worker, signal.SIGKILL)
            if wait_for(lambda: not alive(self.training), 10):
                self.orphan_lived_s = time.monotonic() - killed
        except Exception as e:  # reported by the test, in its own thread
            self.error = e


def lock_is_free(path: Path) -> bool:
    """Whether run_one's lock file ``path`` can be taken now (it is released at once if so)."""
    with open(path, "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
    return True


def test_a_training_process_dies_with_the_runner_that_started_it(tmp_path):
    folder = tmp_path / "MultiNormEnv-v0__td3-plain__seed1"
    parent = subprocess.Popen([sys.executable, "-c", "from pathlib import Path\nfrom experiments.shared import runner\n"
                               f"runner.run_one(Path({str(folder)!r}), ['-c', 'import time; time.sleep(120)'], {{}})"])
    (training,) = wait_for(lambda: [pid for pid, info in processes().items() if info[0] == parent.pid])
    try:
        assert not lock_is_free(tmp_path / f".{folder.name}.lock")  # the run is running
        parent.kill()  # SIGKILL: no chance to clean up
        parent.wait()
        assert wait_for(lambda: not alive(training), 5), "the training process outlived its runner"
    finally:
        if alive(training):
            os.kill(training, signal.SIGKILL)
    assert lock_is_free(tmp_path / f".{folder.name}.lock")  # the run can be resumed now
    assert not runner.is_done(folder, {})


def test_a_run_whose_ray_worker_dies_is_retried_and_resumes_from_its_checkpoint(tmp_path, capsys, monkeypatch):
    ray = pytest.importorskip("ray")
    # Ray (2.61 here) kills a dead worker's process group itself; earlier versions (pyproject allows 2.9 on) do not, and
    # a training process that left the group would escape it: without that cleanup, the runner's own mechanism
    # (killed_with_parent) is what the test sees. Older Rays ignore the variable.
    monkeypatch.setenv("RAY_process_group_cleanup_enabled", "0")
    try:  # normal priority for the workers (Ray's default niceness 15 starves them when CI is busy)
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _system_config={"worker_niceness": 0})
    except Exception as e:  # only where Ray itself cannot run here
        pytest.skip(f"Ray cannot start a local instance here: {type(e).__name__}: {e}")
    results = tmp_path / "grid"
    killer = WorkerKiller(results / VICTIM)
    killer.start()
    try:
        sweep.main([*GRID, "--results", str(results), "--backend", "ray"])
    finally:
        ray.shutdown()
        killer.join(timeout=30)
        if killer.training is not None and alive(killer.training):  # the mechanism failed: leave nothing behind
            os.kill(killer.training, signal.SIGKILL)
    assert killer.error is None, killer.error
    out = capsys.readouterr().out
    assert killer.worker is not None and killer.done_at_kill is False  # killed while it ran
    # the orphaned training process died with its worker (PR_SET_PDEATHSIG), within a moment
    assert killer.orphan_lived_s is not None and killer.orphan_lived_s < 5, killer.orphan_lived_s
    # every run finished once: reported done once, marked done, in one run folder of its own
    for name in RUNS:
        assert [line.split("] ", 1)[1] for line in out.splitlines() if f"] {name}: " in line] == [f"{name}: done"], out
        assert len(list((results / name).glob("runs/*"))) == 1
    done = {name: json.loads((results / name / "done.json").read_text()) for name in RUNS}
    assert done[VICTIM]["resumed"] is True  # the retried task resumed the checkpoint
    assert done[RUNS[1]]["resumed"] is False  # the other run was left alone
    # the resumed run records the provenance of both of its parts, the finished-in-one-go run only its own
    assert [part["commit"] for part in done[VICTIM]["parts"]] == [done[VICTIM]["provenance"]["commit"]] * 2
    assert "parts" not in done[RUNS[1]]
    # and the resumed run's evaluations are those of a run that was never interrupted
    fresh = tmp_path / "fresh"
    sweep.main([*GRID, "--variants", "td3-alh-a", "--results", str(fresh), "--jobs", "1"])
    assert (results / VICTIM / "eval.csv").read_text() == (fresh / VICTIM / "eval.csv").read_text()
