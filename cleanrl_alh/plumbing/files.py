"""Writing a run's files: every file atomically (``save_atomically``), every failed write one sentence
(``OutputError``), and the name of the record a run leaves when a loss stops it (``STOPPED``, written by
``run.Run.check_finite``)."""

from __future__ import annotations

import io
import json
import os
import uuid

import numpy as np

from cleanrl_alh.plumbing.errors import OutputError

STOPPED = "stopped.json"  # in a run folder: the run stopped on a non-finite loss, at this step


def _cause(error: OSError) -> str:
    if isinstance(error, (FileExistsError, NotADirectoryError)):  # a file holds the name of the folder or one above
        return "a file stands where the folder should be"
    return error.strerror or type(error).__name__


def save_atomically(obj, path: str) -> None:
    """Write to a temporary file in the same folder, then rename: a crash never leaves half a file.
    ``obj`` is bytes (written as they are) or anything ``torch.save`` takes. The file gets an ordinary
    file's mode (0666 less the umask), so that others can read it where the umask lets them.
    A write that fails (a full disk, a folder that cannot be created) is an OutputError naming the path and the
    cause, and leaves the file that was there before as it was."""
    folder = os.path.dirname(os.path.abspath(path))
    # not tempfile.mkstemp: its files are 0600 whatever the umask, and the rename would keep that
    tmp = os.path.join(folder, f".tmp-{os.getpid()}-{uuid.uuid4().hex}")
    try:
        os.makedirs(folder, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as e:
        raise OutputError(f"cannot write {path!r} ({_cause(e)}); check that its folder can be written.") from None
    try:
        with os.fdopen(fd, "wb") as f:
            if isinstance(obj, bytes):
                f.write(obj)
            else:
                import torch  # here, not at the top: the readers of eval.csv need no torch

                torch.save(obj, f)
        os.replace(tmp, path)
    except BaseException as e:
        os.unlink(tmp)
        if isinstance(e, OSError) or isinstance(e.__cause__, OSError):  # torch.save wraps the OSError it meets
            os_error = e if isinstance(e, OSError) else e.__cause__
            raise OutputError(f"cannot write {path!r} ({_cause(os_error)}); the file that was there before, if any, "
                              "is kept.") from None
        raise


def check_writable(folder: str, what: str = "the run folder", fix: str = "pick another --runs-dir") -> None:
    """Create ``folder`` and write a file in it, before a run (or a grid of runs) spends any time: an OutputError
    naming ``what`` the folder is, the cause, and the ``fix``, when it cannot be written."""
    try:
        os.makedirs(folder, exist_ok=True)
        probe = os.path.join(folder, f".write-test-{os.getpid()}-{uuid.uuid4().hex}")
        with open(probe, "wb"):
            pass
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"cannot write into {what} {folder!r} ({_cause(e)}); {fix}.") from None


def write_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    """np.savez_compressed, atomically."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    save_atomically(buffer.getvalue(), path)


def write_json(path: str, record: dict, indent: int | None = None) -> None:
    """json.dumps of ``record``, atomically."""
    save_atomically(json.dumps(record, indent=indent).encode(), path)
