"""Running grids of training runs, the one runner every launcher uses: each run one subprocess of an agent script,
a few at a time, skipping the runs that already finished (done.json, with the provenance of every part) and
resuming the unfinished ones."""

from __future__ import annotations

import ctypes
import fcntl
import importlib.metadata
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from cleanrl_alh.plumbing.files import STOPPED

ROOT = Path(__file__).resolve().parents[2]
DONE = "done.json"
PARTS = "parts.json"  # in an unfinished run folder: the provenance of each invocation that trained it so far
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def run_dir_inside(folder: Path) -> Path:
    """The single run folder that a script wrote under --runs-dir ``folder``."""
    runs = sorted(p for p in (folder / "runs").iterdir() if p.is_dir())
    if len(runs) != 1:
        raise RuntimeError(f"expected one run folder in {folder / 'runs'}, found {len(runs)}")
    return runs[0]


# Flags that only add output files (the numbers of a run are the same with or without them), so a run
# finished before a grid added one still counts as that grid's run.
OUTPUT_ONLY_FLAGS = ("--save-value-curves",)


def run_identity(config: dict) -> dict:
    """A run's config without what does not change its numbers: the last invocation's timing and provenance,
    and the output-only flags of its argv."""
    identity = {k: v for k, v in config.items() if k not in ("wall_s", "resumed", "stopped", "provenance", "parts")}
    if "argv" in identity:
        identity["argv"] = [a for a in identity["argv"] if a not in OUTPUT_ONLY_FLAGS]
    return identity


def read_done(folder: Path) -> dict:
    """A finished run's done.json (mark_done): its config and provenance, the wall time of the invocation that
    finished it, whether that one resumed a checkpoint, and where a run that stopped on a non-finite loss stopped."""
    return json.loads((folder / DONE).read_text())


def is_done(folder: Path, config: dict) -> bool:
    """Whether ``folder`` holds a finished run of ``config`` (output-only flags and timing aside)."""
    return (folder / DONE).is_file() and run_identity(read_done(folder)) == run_identity(config)


def cpu_model() -> str:
    """The CPU's model name as the kernel reports it (/proc/cpuinfo), else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def code_revision(root: Path = ROOT) -> dict:
    """The commit of the code at ``root`` and whether its tracked files outside experiments/results differ from
    it (``clean``); both None outside a git checkout (an installed copy, a tarball)."""
    def git(*args):
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout

    try:
        commit = git("rev-parse", "HEAD").strip()
        changes = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!experiments/results")
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "clean": None}
    return {"commit": commit, "clean": not changes.strip()}


def provenance() -> dict:
    """Where a result came from: the code revision, the CPU, and the versions of Python and of the libraries that
    compute its numbers."""
    versions = {}
    for package in ("torch", "gymnasium", "mujoco", "numpy"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {**code_revision(), "cpu": cpu_model(), "machine": platform.machine(),
            "python": platform.python_version(), **versions}


def record_part(folder: Path) -> None:
    """Before an invocation trains the run of ``folder``: its ``provenance()`` appended to PARTS, so that a run
    resumed on other code or another machine records where each of its parts came from."""
    parts = json.loads((folder / PARTS).read_text()) if (folder / PARTS).is_file() else []
    tmp = folder / (PARTS + ".tmp")
    tmp.write_text(json.dumps([*parts, provenance()], indent=1, sort_keys=True))
    os.replace(tmp, folder / PARTS)


def mark_done(folder: Path, config: dict, wall_s: float | None = None, resumed: bool = False,
              stopped: dict | None = None) -> None:
    """done.json: the run's config and ``provenance()``, plus the wall time of the invocation that finished it and
    whether that invocation resumed a checkpoint (then wall_s covers only the last part of the run), for a run
    that stopped on a non-finite loss, where (``stopped``: step, loss and value), and for a resumed run the
    provenance of each part (``parts``, first to last, from PARTS)."""
    tmp = folder / (DONE + ".tmp")
    record = {**config, "provenance": provenance()}
    if resumed and (folder / PARTS).is_file():
        record["parts"] = json.loads((folder / PARTS).read_text())
    if wall_s is not None:
        record.update(wall_s=round(wall_s, 1), resumed=resumed)
    if stopped is not None:
        record = {**record, "stopped": stopped}
    tmp.write_text(json.dumps(record, indent=1, sort_keys=True))
    os.replace(tmp, folder / DONE)


FINISH_FAILED = -1000  # run_one's code for a run that ended well but whose ``finish`` raised


def killed_with_parent():
    """A ``preexec_fn`` that has the kernel kill the child (SIGKILL) when the thread that started it ends, also
    when its process is killed outright (a lost Ray worker), so that no orphaned run goes on writing into its
    folder; None off Linux, which has no such call."""
    if not sys.platform.startswith("linux"):
        return None
    # looked up here, in the parent: the child runs nothing but the call between fork and exec
    prctl, parent = ctypes.CDLL(None, use_errno=True).prctl, os.getpid()

    def preexec():
        prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
        if os.getppid() != parent:  # the parent died before prctl took effect: no signal will come
            os._exit(1)

    return preexec


def call_script(argv: list[str], log: Path, keep_open: tuple[int, ...] = ()) -> int:
    """Run ``python <argv>`` in the repository root, its output appended to ``log``, killed with its parent
    (killed_with_parent); ``keep_open``: file descriptors it inherits. Returns its exit code."""
    with open(log, "a") as out:
        return subprocess.call([sys.executable, *argv], stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                               pass_fds=keep_open, preexec_fn=killed_with_parent())


def stop_record(folder: Path) -> dict | None:
    """What the run of ``folder`` wrote when it stopped on a non-finite loss (STOPPED), or None."""
    records = sorted(folder.glob(f"runs/*/{STOPPED}"))
    return json.loads(records[-1].read_text()) if records else None


def run_one(folder: Path, argv: list[str], config: dict, finish=None) -> tuple[Path, int | None]:
    """Run `python <argv> --runs-dir folder/runs`, logging to folder/log.txt.

    An unfinished folder resumes from its checkpoint when it has one (argv should then carry
    --checkpoint-frequency), else it is cleared first. ``finish(folder)`` runs after a successful
    run, before the folder is marked done. A run that stops on a non-finite loss has a result too (its
    evaluations up to there): it is finished and marked done with where it stopped, not retried. A run that
    another command is running right now (two sweeps over one results folder) is left to it; so is one whose
    training process outlives the runner that started it, until that process has died with it. Returns
    (folder, exit code, or None when left); 0 for a run that stopped on a non-finite loss."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    with open(folder.parent / f".{folder.name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released when the file closes, or the process dies
        except BlockingIOError:
            return folder, None
        if is_done(folder, config):  # finished by the other command while this one waited in line
            return folder, 0
        checkpoints = sorted(folder.glob("runs/*/checkpoint.pt"))
        if checkpoints:
            argv = [*argv, "--resume", str(checkpoints[-1])]
        else:
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir(parents=True)
        record_part(folder)
        start = time.time()
        # the training process holds the lock too: where this runner is killed (a lost Ray worker), the folder
        # stays locked until the training process has died with it, so a retry never trains beside it
        code = call_script([*argv, "--runs-dir", str(folder / "runs")], folder / "log.txt",
                           keep_open=(lock.fileno(),))
        stopped = stop_record(folder) if code != 0 else None
        if stopped is not None:
            code = 0
        if code == 0 and finish is not None:
            try:
                finish(folder)
            except Exception as e:  # reported at once as this run's failure, not when the whole grid ends
                with open(folder / "log.txt", "a") as log:
                    log.write(f"finishing the run failed: {type(e).__name__}: {e}\n")
                code = FINISH_FAILED
        if code == 0:
            mark_done(folder, config, time.time() - start, resumed=bool(checkpoints), stopped=stopped)
    return folder, code


def report(folder: Path, code: int | None, n: int, total: int) -> None:
    """Print one line of a grid's progress: run ``n`` of ``total`` and what became of it (run_one's ``code``)."""
    if code is None:
        status = "left to the other command that is running it"
    else:
        why = "its results could not be recorded" if code == FINISH_FAILED else f"exit {code}"
        status = "done" if code == 0 else f"FAILED ({why}, see {folder / 'log.txt'})"
        stopped = read_done(folder).get("stopped") if code == 0 else None
        if stopped:
            status += f" (stopped at step {stopped['step']}: {stopped['loss']} became {stopped['value']})"
    print(f"[{n}/{total}] {folder.name}: {status}", flush=True)


def run_all(jobs: list[tuple[Path, list[str], dict]], workers: int, finish=None) -> list[Path]:
    """Run the (folder, script argv, config) jobs with ``run_one``, ``workers`` at a time.

    A folder whose done.json holds the same config is skipped. Returns the folders of the runs
    that failed (their log is folder/log.txt)."""
    todo = [job for job in jobs if not is_done(job[0], job[2])]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs already finished; running {len(todo)} "
          f"with {workers} at a time", flush=True)
    failed = []
    # threads suffice: each run is its own process, the threads only wait for them
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_one, *job, finish=finish) for job in todo]
        for n, future in enumerate(as_completed(futures), 1):
            folder, code = future.result()
            report(folder, code, n, len(todo))
            if code not in (0, None):
                failed.append(folder)
    return failed
