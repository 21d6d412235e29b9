"""What the experiment commands write: each report file (results.md, account.md, the figures) atomically, through
the scripts' own writer (cleanrl_alh.plumbing.files.save_atomically, which also makes the file's folder), so that a
report is never left half written over the one before; and the folder a grid writes its runs into, checked before
any run starts. A file or folder that cannot be written ends the command in one sentence."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from cleanrl_alh.plumbing.errors import OutputError
from cleanrl_alh.plumbing.files import check_writable, save_atomically


def one_sentence(write: Callable[[], None]) -> None:
    """Run ``write``; its OutputError ends the command (SystemExit) with that sentence, without a traceback."""
    try:
        write()
    except OutputError as e:
        raise SystemExit(f"error: {e}") from None


def write_report(path: Path, data: str | bytes) -> None:
    """``data`` (text or bytes) into ``path``, atomically."""
    one_sentence(lambda: save_atomically(data.encode() if isinstance(data, str) else data, str(path)))


def check_output_folder(folder: Path, what: str = "the results folder", flag: str = "--results") -> None:
    """Make the folder a grid writes its runs into (``what``, given by ``flag``) and write a file in it before any
    run starts, rather than every run failing on its own."""
    one_sentence(lambda: check_writable(str(folder), what, f"give {flag} a folder that can be written"))
