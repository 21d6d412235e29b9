"""The command line of an agent script: tyro's parse of its Args, with a checkpoint's own flags as the defaults
beside --resume PATH, and the errors that end a script in one sentence."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
from collections.abc import Iterator

from cleanrl_alh.plumbing.checkpoints import load_checkpoint
from cleanrl_alh.plumbing.errors import ConfigError, OutputError

RENAMED = {"--evaluate-checkpoint": "--evaluate-model"}  # old spelling: refused, with a pointer to the new one


def resume_path(argv: list[str]) -> str | None:
    """The value of --resume on a command line (``--resume PATH`` or ``--resume=PATH``), or None."""
    for i, arg in enumerate(argv):
        if arg == "--resume" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--resume="):
            return arg.split("=", 1)[1]
    return None


def parse_command_line(args_class, script: str, argv: list[str] | None = None):
    """``tyro.cli(args_class)`` of a script's command line. Beside ``--resume PATH``, the checkpoint's own
    flags are the defaults: ``--resume PATH`` alone continues the run as it was started, and a flag given
    with it overrides the checkpoint's value (the script then refuses algorithm flags that differ)."""
    import tyro

    argv = sys.argv[1:] if argv is None else argv
    for arg in argv:
        if (old := arg.split("=", 1)[0]) in RENAMED:
            raise ConfigError(f"{old} is now {RENAMED[old]} (it takes a model file written by --save-model); "
                              f"spell it {RENAMED[old]}.")
    path = resume_path(argv)
    if path is None:
        return tyro.cli(args_class, args=argv)
    saved = load_checkpoint(path, script, required=("args",), trusted=True)["args"]
    names = {field.name for field in dataclasses.fields(args_class)}
    return tyro.cli(args_class, args=argv, default=args_class(**{k: v for k, v in saved.items() if k in names}))


@contextlib.contextmanager
def one_sentence_errors(script: str) -> Iterator[None]:
    """A ConfigError, an OutputError or a non-finite loss inside ends the process with one sentence, never a
    traceback::

        with one_sentence_errors("td3_alh"):
            args = parse_command_line(Args, "td3_alh")
            (evaluate_model if args.evaluate_model else main)(args)
    """
    try:
        yield
    except (ConfigError, OutputError, FloatingPointError) as error:
        raise SystemExit(f"{script}.py: error: {error}") from None
