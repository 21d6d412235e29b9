"""The checks of a script's flags before anything is built: the rules the scripts' numeric flags share, switches
that apply only with hypotheses, the budget, the batch and buffer sizes, and a resumed run's flags against its
checkpoint's. Each failure is a ``ConfigError``: one sentence that says what is wrong and how to fix it."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable

from cleanrl_alh.plumbing.env_ids import env_spec, is_multinorm
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.hypotheses import mini_batch_size
from cleanrl_alh.plumbing.rules import ALH_SWITCHES, EVAL_FIELDS, RUN_CONTROL_FIELDS, flag


def check_ranges(args, rules: dict[str, tuple[Callable[[float], bool], str]]) -> None:
    """Raise ConfigError for the first field of ``args`` whose value fails its rule.

    ``rules`` maps a field name to (predicate that must hold, the phrase that completes "must be
    ..."), e.g. ``{"tau": (lambda x: 0 < x <= 1, "in (0, 1]")}``. ``positive`` and ``non_negative``
    also refuse NaN and inf. A field whose value is None (an unset optional) is not checked."""
    for name, (ok, meaning) in rules.items():
        value = getattr(args, name)
        if value is not None and not ok(value):
            finite = not isinstance(value, float) or math.isfinite(value)
            raise ConfigError(f"{flag(name)} must be {meaning}{'' if finite else ' and finite'}, got {value}.")


def given_flags(args, names: Iterable[str]) -> list[str]:
    """The command-line spelling of each field of ``names`` whose value is not its default, as it was given:
    ``--no-detach`` for a bool turned off, ``--adaptive`` for one turned on, ``--sigma`` for any other."""
    defaults = {field.name: field.default for field in dataclasses.fields(args)}
    out = []
    for name in names:
        value = getattr(args, name)
        if value != defaults[name]:
            out.append(flag(("no_" if value is False else "") + name))
    return out


def check_alh_only(args, names: Iterable[str]) -> None:
    """Refuse ALH-only switches (``names``) beside --no-hypothesis, which would otherwise run the plain agent
    without a word."""
    if not args.hypothesis and (given := given_flags(args, names)):
        one = len(given) == 1
        raise ConfigError(f"{', '.join(given)} only appl{'ies' if one else 'y'} to an agent with hypotheses, not "
                          f"with --no-hypothesis; drop {'it' if one else 'them'}, or drop --no-hypothesis.")


def check_model_evaluation(args) -> None:
    """The one rule of every script for flags that do nothing under --evaluate-model: the model file's own flags
    rebuild its networks, so every flag but EVAL_FIELDS (those the evaluation reads) is refused."""
    ignored = given_flags(args, [field.name for field in dataclasses.fields(args) if field.name not in EVAL_FIELDS])
    if ignored:
        raise ConfigError(f"--evaluate-model takes the model's flags from its file, so {', '.join(ignored)} "
                          f"cannot apply; drop {'them' if len(ignored) > 1 else 'it'}.")


def check_total_steps(total_timesteps: int, start_step: int) -> None:
    """Refuse a resumed run whose checkpoint is past --total-timesteps."""
    if total_timesteps < start_step:
        raise ConfigError(f"--total-timesteps ({total_timesteps}) must be at least the checkpoint's step "
                          f"({start_step}): a run cannot go back.")


def check_trains(total_timesteps: int, learning_starts: int, save_model: bool) -> None:
    """Refuse a run that would save an untrained model."""
    if save_model and total_timesteps <= learning_starts:
        raise ConfigError(f"--total-timesteps ({total_timesteps}) must be above --learning-starts "
                          f"({learning_starts}) with --save-model: no gradient update would happen, so the "
                          "saved model would be untrained.")


def check_mini_batch(batch_size: int, mini_batch: int | None) -> None:
    b_mini = mini_batch_size(batch_size, mini_batch)
    if not 1 <= b_mini <= batch_size:
        raise ConfigError(f"--mini-batch-size must be in [1, --batch-size = {batch_size}], got {b_mini}.")
    if batch_size < 3:
        raise ConfigError("--batch-size must be at least 3 with hypotheses (the weak model splits the batch).")


def check_online_args(args, rules: dict) -> None:
    """The checks every online script makes of its flags before anything is built: each numeric flag against
    ``rules``, ALH-only switches, the budget, batch and buffer sizes, the stand-in controls, the env id, the
    MultiNormEnv-only flags and the optional packages that flags need."""
    check_ranges(args, rules)
    check_alh_only(args, ALH_SWITCHES)
    check_trains(args.total_timesteps, args.learning_starts, args.save_model)
    if args.learning_starts < args.batch_size:
        raise ConfigError(f"--learning-starts ({args.learning_starts}) must be at least --batch-size "
                          f"({args.batch_size}): the first update samples a full batch.")
    if args.buffer_size < args.batch_size:
        raise ConfigError(f"--buffer-size ({args.buffer_size}) must be at least --batch-size ({args.batch_size}).")
    if args.hypothesis:
        check_mini_batch(args.batch_size, args.mini_batch_size)
    if args.hypothesis and getattr(args, "stand_in_hypothesis", "none") != "none":  # td3_alh.py's controls
        raise ConfigError("--stand-in-hypothesis is a control for plain TD3: add --no-hypothesis, or drop it.")
    env_spec(args.env_id)  # an unknown id, or a module:id whose module does not import: one sentence
    for name in ("bias_scheme", "save_value_curves"):
        if getattr(args, name) and not is_multinorm(args.env_id):
            raise ConfigError(f"{flag(name)} only applies to MultiNormEnv-v0, not {args.env_id!r}.")
    if args.capture_video:
        try:
            import moviepy  # noqa: F401
        except ImportError:
            raise ConfigError("--capture-video needs moviepy: pip install 'cleanrl-alh[video]'.") from None


def check_same_flags(args, saved: dict, run_control: set[str] = RUN_CONTROL_FIELDS) -> None:
    """Refuse to resume a checkpoint whose algorithm flags (all but ``run_control``) differ from ``args``.
    A flag newer than the checkpoint counts as its default there, so older checkpoints still resume."""
    defaults = {field.name: field.default for field in dataclasses.fields(args)}
    differ = [k for k, v in dataclasses.asdict(args).items() if k not in run_control and saved.get(k, defaults[k]) != v]
    if differ:
        given = ", ".join(f"{flag(k)} {getattr(args, k)}" for k in differ)
        theirs = ", ".join(f"{flag(k)} {saved.get(k, defaults[k])}" for k in differ)
        raise ConfigError(f"{given} {'differs' if len(differ) == 1 else 'differ'} from the checkpoint's ({theirs}): "
                          "drop it to resume with the checkpoint's flags, or start a fresh run.")
