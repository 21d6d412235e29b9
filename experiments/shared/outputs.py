"""Writing a report's files (results.md, account.md, the figures): each one atomically, through the scripts' own
writer (cleanrl_alh.plumbing.files.save_atomically, which also makes the file's folder), so that a report is never
left half written over the one before; a file that cannot be written ends the command in one sentence."""

from __future__ import annotations

from pathlib import Path

from cleanrl_alh.plumbing.errors import OutputError
from cleanrl_alh.plumbing.files import save_atomically


def write_report(path: Path, data: str | bytes) -> None:
    """``data`` (text or bytes) into ``path``, atomically; SystemExit with OutputError's sentence when it fails."""
    try:
        save_atomically(data.encode() if isinstance(data, str) else data, str(path))
    except OutputError as e:
        raise SystemExit(f"error: {e}") from None
