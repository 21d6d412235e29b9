"""An output that cannot be written is one sentence naming the path and the cause, in every script: a run folder that
cannot be made, checked before any training; a result file, checkpoint or model file whose write fails; an
experiment command's report, or a grid's results folder, that cannot be written; and a failed write never costs the
file that was there before."""

import errno
import os
import subprocess
import sys

import pytest
import torch

from cleanrl_alh.plumbing import files
from cleanrl_alh.plumbing.errors import OutputError
from cleanrl_alh.plumbing.files import save_atomically
from experiments import sweep
from experiments.case_study import account
from experiments.case_study import run as case_study
from experiments.mujoco import family_h
from experiments.offline import make_datasets
from experiments.shared import runner
from experiments.shared.outputs import write_report
from tests.conftest import ROOT, run_dir_of

TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, hidden_dim=32, eval_frequency=100, eval_episodes=1, log_frequency=50,
            progress=False, cuda=False, torch_threads=1)


def test_a_run_folder_that_cannot_be_made_is_refused_before_training(script, tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    trained = []
    monkeypatch.setattr(script, "evaluate", lambda *a, **k: trained.append(1))
    with pytest.raises(OutputError) as error:
        script.main(script.Args(**TINY, runs_dir=str(blocker / "runs")))
    message = str(error.value)
    assert message.startswith(f"cannot write into the run folder '{blocker / 'runs'}{os.sep}")
    assert "(a file stands where the folder should be)" in message and "pick another --runs-dir" in message
    assert "\n" not in message
    assert not trained


def test_from_the_command_line_it_is_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    result = subprocess.run([sys.executable, str(ROOT / "cleanrl_alh" / "ddpg_alh.py"), "--env-id", "MultiNormEnv-v0",
                             "--runs-dir", str(blocker / "runs"), "--total-timesteps", "10", "--learning-starts",
                             "5", "--batch-size", "4", "--no-progress"], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("ddpg_alh.py: error: cannot write into the run folder")


def full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_checkpoint_that_cannot_be_written_keeps_the_one_before(script, tmp_path, monkeypatch):
    args = script.Args(**{**TINY, "runs_dir": str(tmp_path), "checkpoint_frequency": 100, "total_timesteps": 200})
    saves = []

    def torch_save(obj, f, *a, **k):  # the second checkpoint meets a full disk
        saves.append(obj.get("step") if isinstance(obj, dict) else None)
        if obj.get("step") == 200 if isinstance(obj, dict) else False:
            full_disk()
        return real_save(obj, f, *a, **k)

    real_save = torch.save
    monkeypatch.setattr(torch, "save", torch_save)
    with pytest.raises(OutputError) as error:
        script.main(args)
    run = run_dir_of(tmp_path)
    message = str(error.value)
    assert message == (f"cannot write {str(run / 'checkpoint.pt')!r} (No space left on device); the file that was "
                       "there before, if any, is kept.")
    assert torch.load(run / "checkpoint.pt", weights_only=False)["step"] == 100  # the earlier one, whole
    assert [p.name for p in run.iterdir() if p.name.startswith(".tmp-")] == []  # no half-written file left


def test_result_files_that_cannot_be_written_are_one_sentence(tmp_path, monkeypatch):
    path = tmp_path / "eval.csv"
    path.write_bytes(b"before")
    monkeypatch.setattr(files.os, "replace", full_disk)
    with pytest.raises(OutputError, match=r"^cannot write .*eval.csv' \(No space left on device\); the file that was "
                                          r"there before, if any, is kept\.$"):
        save_atomically(b"after", str(path))
    assert path.read_bytes() == b"before" and sorted(p.name for p in tmp_path.iterdir()) == ["eval.csv"]
    with pytest.raises(OutputError, match=r"^cannot write .*x.npz' \(a file stands where the folder should be\); "
                                          r"check that its folder can be written\.$"):
        save_atomically(b"", str(path / "x.npz"))  # a folder that is a file


def test_a_report_that_cannot_be_written_is_one_sentence_and_keeps_the_one_before(tmp_path, monkeypatch):
    """The experiment commands' reports go through outputs.write_report: an --out under a file, or a write that
    fails, ends the command in one sentence, and the report written before stays as it was."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    results = tmp_path / "results"
    results.mkdir()
    with pytest.raises(SystemExit, match=r"^error: cannot write '.*a_file/h.md' \(a file stands where the folder "
                                         r"should be\); check that its folder can be written\.$"):
        family_h.main(["--results", str(results), "--out", str(blocker / "h.md")])
    with pytest.raises(SystemExit, match=r"^error: cannot write '.*a_file/out/account.md' \(a file stands"):
        account.main(["--results-root", str(results), "--out", str(blocker / "out"), "--parts", "w"])
    page = tmp_path / "h.md"
    family_h.main(["--results", str(results), "--out", str(page)])
    before = page.read_text()
    monkeypatch.setattr(files.os, "replace", full_disk)
    with pytest.raises(SystemExit, match=r"No space left on device\); the file that was there before, if any, is kept"):
        write_report(page, "after")
    assert page.read_text() == before and sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "h.md", "results"]


def test_a_grid_whose_output_folder_cannot_be_written_is_one_sentence_before_any_run(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    started = []
    monkeypatch.setattr(runner, "call_script", lambda *a, **k: started.append(a) or 1)
    for main, grid in ((sweep.main, ["--envs", "MultiNormEnv-v0", "--variants", "td3-plain", "--seeds", "1"]),
                       (case_study.main, ["--agents", "td3", "--seeds", "1"])):
        with pytest.raises(SystemExit, match=r"^error: cannot write into the results folder '.*a_file/grid' \(a file "
                                             r"stands where the folder should be\); give --results a folder that can "
                                             r"be written\.$"):
            main([*grid, "--results", str(blocker / "grid")])
    with pytest.raises(SystemExit, match=r"^error: cannot write into the behaviour runs' folder '.*a_file/work' .*; "
                                         r"give --work-dir a folder that can be written\.$"):
        make_datasets.main(["--preset", "small", "--work-dir", str(blocker / "work")])
    assert not started
