"""Run plumbing that every agent script needs, kept in one place as CleanRL keeps its buffers and
evals in cleanrl_utils: one-sentence errors, environment ids, the scaling of bounded observations,
atomic writes, checkpoint and model files, the eval CSV, the TensorBoard writer of a (possibly
resumed) run, and snapshots of a vector env.

The algorithms stay in the scripts; nothing here knows about TD3, DDPG or hypotheses.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import importlib
import io
import json
import math
import os
import pickle
import sys
import uuid
from collections.abc import Callable, Iterable

import cloudpickle
import gymnasium as gym
import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter


class ConfigError(ValueError):
    """A flag or input that cannot work; the scripts print it as one sentence and exit."""


def flag(name: str) -> str:
    """The command-line spelling of an Args field: ``learning_rate`` -> ``--learning-rate``."""
    return "--" + name.replace("_", "-")


def positive(x) -> bool:
    return math.isfinite(x) and x > 0  # also False for NaN and inf


def non_negative(x) -> bool:
    return math.isfinite(x) and x >= 0


# np.random.seed takes integers in [0, 2**32 - 1] only
NUMPY_SEED = (lambda x: 0 <= x < 2**32, f"in [0, {2**32 - 1}] (numpy's seed range)")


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


def check_budget(args, start_step: int = 0) -> None:
    """Refuse a run that would save an untrained model, or that a resumed checkpoint has already finished."""
    if args.total_timesteps < start_step:
        raise ConfigError(f"--total-timesteps ({args.total_timesteps}) must be at least the checkpoint's step "
                          f"({start_step}): a run cannot go back.")
    if args.save_model and args.total_timesteps <= args.learning_starts:
        raise ConfigError(f"--total-timesteps ({args.total_timesteps}) must be above --learning-starts "
                          f"({args.learning_starts}) with --save-model: no gradient update would happen, so the "
                          "saved model would be untrained.")


def check_same_flags(args, saved: dict, run_control: set[str]) -> None:
    """Refuse to resume a checkpoint whose algorithm flags (all but ``run_control``) differ from ``args``.
    A flag newer than the checkpoint counts as its default there, so older checkpoints still resume."""
    defaults = {field.name: field.default for field in dataclasses.fields(args)}
    differ = [k for k, v in dataclasses.asdict(args).items() if k not in run_control and saved.get(k, defaults[k]) != v]
    if differ:
        given = ", ".join(f"{flag(k)} {getattr(args, k)}" for k in differ)
        theirs = ", ".join(f"{flag(k)} {saved.get(k, defaults[k])}" for k in differ)
        raise ConfigError(f"{given} {'differs' if len(differ) == 1 else 'differ'} from the checkpoint's ({theirs}): "
                          "drop it to resume with the checkpoint's flags, or start a fresh run.")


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
    path = resume_path(argv)
    if path is None:
        return tyro.cli(args_class, args=argv)
    saved = load_checkpoint(path, script, required=("args",), trusted=True)["args"]
    names = {field.name for field in dataclasses.fields(args_class)}
    return tyro.cli(args_class, args=argv, default=args_class(**{k: v for k, v in saved.items() if k in names}))


MULTINORM_ID, MULTINORM_ENTRY_POINT = "MultiNormEnv-v0", "envs.multinorm:MultiNormEnv"


def env_spec(env_id: str) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, found as ``gym.make`` finds it: ``my_pkg:MyEnv-v0`` imports
    ``my_pkg`` (which registers ``MyEnv-v0``) first. The project's ``MultiNormEnv-v0`` is registered by
    importing its ``envs`` package here, on first use only, so that a copied script runs beside a
    research repository's own ``envs`` package on any other environment."""
    module, _, name = env_id.rpartition(":")
    try:
        if module:
            importlib.import_module(module)
        elif name == MULTINORM_ID and name not in gym.registry:
            importlib.import_module("envs")
    except Exception as e:
        what = f"module {module!r} of --env-id {env_id!r}" if module else "the project's envs package"
        raise ConfigError(f"cannot import {what} ({type(e).__name__}: {e}); check that it is importable from "
                          "here (installed, or on PYTHONPATH).") from None
    if name == MULTINORM_ID and not module and name not in gym.registry:
        shadow = getattr(sys.modules.get("envs"), "__file__", None)
        raise ConfigError(f"{MULTINORM_ID} is registered by this project's envs package, but the envs package "
                          f"found here is another one ({shadow}); run from a folder where Python finds "
                          "cleanrl-alh's envs, or pick another environment.")
    if name not in gym.registry:
        hint = f" (importing {module!r} did not register it)" if module else ""
        raise ConfigError(f"unknown environment id {name!r}{hint}: pick a registered id such as 'Hopper-v4' or "
                          "'MultiNormEnv-v0', or 'my_module:MyEnv-v0' for an env that my_module registers.")
    return gym.spec(name)


def is_multinorm(env_id: str) -> bool:
    """Whether ``env_id`` (registered: see ``env_spec``) is the paper's case-study environment."""
    return env_spec(env_id).entry_point == MULTINORM_ENTRY_POINT


class BoundedObsScaling:
    """x -> (x - centre) / half_range on the observation dimensions whose Box has both bounds finite,
    mapping them onto [-1, 1]; the other dimensions pass unchanged ((x - 0) / 1 == x exactly), in float32.
    ``wrap(env)`` puts it around an env as gymnasium's ``TransformObservation``; ``raw(y)`` maps back.

    Written here rather than with gymnasium's ``RescaleObservation`` (g x + b): (x - c) / h is exact at
    the bounds, where g x + b is off by a rounding for most values (and at 600 lands on 1 only by luck),
    and it gives bit for bit the inputs that sac_alh.py's networks computed when they scaled themselves.

    Example:
        >>> scaling = BoundedObsScaling(gym.spaces.Box(np.array([0.0, -np.inf]), np.array([600.0, np.inf])))
        >>> scaling(np.array([0.0, 5.0])).tolist(), scaling(np.array([450.0, -2.5])).tolist()
        ([-1.0, 5.0], [0.5, -2.5])
    """

    def __init__(self, space: gym.spaces.Box):
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.bounded = np.isfinite(low) & np.isfinite(high)
        finite_low, finite_high = np.where(self.bounded, low, -1.0), np.where(self.bounded, high, 1.0)
        self.centre = ((finite_high + finite_low) / 2).astype(np.float32)  # 0 where unbounded
        self.half_range = ((finite_high - finite_low) / 2).astype(np.float32)  # 1 where unbounded
        self.space = gym.spaces.Box(np.where(self.bounded, -1.0, low).astype(np.float32),
                                    np.where(self.bounded, 1.0, high).astype(np.float32), dtype=np.float32)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float32) - self.centre) / self.half_range

    def raw(self, y: np.ndarray) -> np.ndarray:
        """The raw observation of a scaled one (equal up to a float32 rounding: 3e-5 on [0, 600])."""
        return np.asarray(y, dtype=np.float32) * self.half_range + self.centre

    def wrap(self, env: gym.Env) -> gym.Env:
        return gym.wrappers.TransformObservation(env, self, self.space)


def obs_scaling(space: gym.spaces.Box, enabled: bool) -> BoundedObsScaling | None:
    """The scaling of ``--scale-bounded-obs``, or None where it is off or would change nothing (no
    dimension with both bounds finite, as on MuJoCo): then the env and every number stay exactly raw."""
    if not enabled or not (np.isfinite(space.low) & np.isfinite(space.high)).any():
        return None
    return BoundedObsScaling(space)


class HypothesisInput:
    """The map from the states the actor and critics see to the states the hypothesis model reads, where the two
    differ (--hypothesis-input-scale): ``to_raw``: the networks see ``scaling``'s scaled states and M the raw ones
    (``scaling.raw``, equal to the env's raw state up to a float32 rounding); else the networks see raw states
    and M ``scaling``'s scaled ones (exactly those of --scale-bounded-obs). Takes numpy arrays (the adaptive
    wrapper's tuples) and torch tensors (replay batches, on their own device), in float32."""

    def __init__(self, scaling: BoundedObsScaling, to_raw: bool):
        self.scaling, self.to_raw = scaling, to_raw

    def __call__(self, s):
        if not isinstance(s, torch.Tensor):
            return self.scaling.raw(s) if self.to_raw else self.scaling(s)
        centre, half_range = (torch.as_tensor(x, device=s.device)
                              for x in (self.scaling.centre, self.scaling.half_range))
        return s * half_range + centre if self.to_raw else (s - centre) / half_range


def hypothesis_input(space: gym.spaces.Box, scale_bounded_obs: bool, choice: str) -> HypothesisInput | None:
    """The map of --hypothesis-input-scale ``choice`` ("same", "raw" or "scaled") for networks that see
    ``space``'s states scaled or not (``scale_bounded_obs``), or None where M reads what the networks see (the
    default, and every choice on a space without a dimension with both bounds finite, as MuJoCo's)."""
    scaling = obs_scaling(space, True)
    if choice == "same" or scaling is None or (choice == "scaled") == scale_bounded_obs:
        return None
    return HypothesisInput(scaling, to_raw=scale_bounded_obs)


def save_atomically(obj, path: str) -> None:
    """Write to a temporary file in the same folder, then rename: a crash never leaves half a file.
    ``obj`` is bytes (written as they are) or anything ``torch.save`` takes. The file gets an ordinary
    file's mode (0666 less the umask), so that others can read it where the umask lets them."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    # not tempfile.mkstemp: its files are 0600 whatever the umask, and the rename would keep that
    tmp = os.path.join(folder, f".tmp-{os.getpid()}-{uuid.uuid4().hex}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            if isinstance(obj, bytes):
                f.write(obj)
            else:
                torch.save(obj, f)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def load_checkpoint(path: str, script: str, required: Iterable[str] = ("args", "actor"), trusted: bool = False) -> dict:
    """Load a file written by ``script`` (e.g. "td3_alh"): a saved model, or with ``trusted`` a
    training checkpoint.

    A saved model (``--save-model``) holds tensors and plain containers only, and is loaded with
    ``weights_only=True``: a model file from elsewhere cannot run code. A training checkpoint also
    holds pickled envs and RNG states, which only a full unpickling restores; ``trusted=True``
    (``--resume``) allows that, so resume your own checkpoints only."""
    if not os.path.isfile(path):
        raise ConfigError(f"checkpoint {path!r} does not exist.")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=not trusted)
    except pickle.UnpicklingError as e:
        if trusted or "Unsupported global" not in str(e):
            raise ConfigError(f"cannot read checkpoint {path!r}: the file is corrupt or not a checkpoint; "
                              "use another one or start a fresh run.") from None
        raise ConfigError(f"{path!r} holds pickled objects (a training checkpoint, or a file from elsewhere) and "
                          "is not loaded here for safety: pass a model file written by --save-model, or resume "
                          "your own checkpoint with --resume.") from None
    except Exception as e:
        raise ConfigError(f"cannot read checkpoint {path!r} ({type(e).__name__}): the file is corrupt or "
                          "not a checkpoint; use another one or start a fresh run.") from None
    if not isinstance(ckpt, dict) or ckpt.get("script") != script or any(k not in ckpt for k in required):
        raise ConfigError(f"{path!r} is not a {script}.py checkpoint (missing entries); was it written by "
                          "another script?")
    return ckpt


def saved_args(args_class, ckpt: dict, **overrides):
    """The ``args_class`` a checkpoint or model file was written with, ``overrides`` replacing some fields.
    A field the file lacks (a flag newer than the file) takes its default; one this version lacks is dropped."""
    names = {field.name for field in dataclasses.fields(args_class)}
    return args_class(**{**{k: v for k, v in ckpt["args"].items() if k in names}, **overrides})


def load_weights(path: str, script: str, ckpt: dict, modules: dict) -> None:
    """``module.load_state_dict(ckpt[key])`` for each key and module (or optimizer; None: skipped) of a file
    written by ``script``. The modules are built from the file's own flags, so one whose tensors do not fit comes
    from another version of the script: one sentence, not a traceback."""
    for key, module in modules.items():
        if module is None:
            continue
        try:
            module.load_state_dict(ckpt[key])
        except (RuntimeError, KeyError, ValueError, TypeError, AttributeError) as e:
            raise ConfigError(f"{path!r} does not fit the networks of this {script}.py ({key}: {type(e).__name__}); "
                              "it was written by another version of the script: use that version.") from None


def rng_state(device: torch.device) -> dict:
    """Every random generator a run draws from, for a checkpoint."""
    import random

    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state() if device.type == "cuda" else None}


def set_rng_state(state: dict, device: torch.device) -> None:
    import random

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and state["cuda"] is not None:
        torch.cuda.set_rng_state(state["cuda"])


def open_writer(run_dir: str, args, resumed_step: int | None = None) -> SummaryWriter:
    """The run's TensorBoard writer, with the hyperparameter table on a fresh run.

    On resume, ``purge_step`` makes TensorBoard drop what the interrupted run logged after the
    checkpoint, so each step appears once in one clean curve."""
    if resumed_step is not None:
        return SummaryWriter(run_dir, purge_step=resumed_step)
    writer = SummaryWriter(run_dir)
    table = "\n".join(f"|{key}|{value}|" for key, value in vars(args).items())
    writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{table}")
    return writer


STOPPED = "stopped.json"  # in a run folder: the run stopped on a non-finite loss, at this step


def check_finite(losses: dict[str, torch.Tensor], step: int, run_dir: str) -> None:
    """Stop the run with the loss's name and step when a loss is NaN or infinite. ``stopped.json`` in the run
    folder says where, so that an experiment grid counts the stop as that run's result rather than retrying it."""
    for name, value in losses.items():
        if not torch.isfinite(value).all():
            record = {"step": step, "loss": name, "value": str(value.item())}
            save_atomically(json.dumps(record).encode(), os.path.join(run_dir, STOPPED))
            raise FloatingPointError(
                f"loss {name} became {value.item()} at step {step}; stopping. The last checkpoint "
                f"(if any) in {run_dir} is kept from before the failure.")


def write_eval_csv(path: str, rows: list[dict], score: Callable[[float], float] | None = None) -> None:
    """One line per evaluation: step, mean, std, then every episode's return. With ``score`` (a
    normalised score of a return), the columns score_mean and score_std come after std."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    n = max(len(r["returns"]) for r in rows)
    extra = ["score_mean", "score_std"] if score is not None else []
    writer.writerow(["step", "mean", "std", *extra] + [f"return_{i}" for i in range(n)])
    for r in rows:
        cells = [r["step"], f"{np.mean(r['returns']):.6f}", f"{np.std(r['returns']):.6f}"]
        if score is not None:
            scores = [score(x) for x in r["returns"]]
            cells += [f"{np.mean(scores):.6f}", f"{np.std(scores):.6f}"]
        writer.writerow(cells + [f"{x:.6f}" for x in r["returns"]])
    save_atomically(buffer.getvalue().encode(), path)


def write_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    """np.savez_compressed, atomically."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    save_atomically(buffer.getvalue(), path)


def write_eval_states(path: str, eval_states: dict[int, list]) -> None:
    """eval_states.npz, atomically, from {evaluation step: one record per episode}: ``step{k}_episode{i}`` holds
    the episode's raw states (T + 1, |s|), ``..._actions`` its executed actions (T, |a|) and, for an agent with
    hypotheses, ``..._h_norms`` the norm of the h' each action was chosen with (T,). A record is the dict of
    ``evaluate`` (its "states", "actions", "h_norms"), or the states array alone (checkpoints of older runs)."""
    arrays = {}
    for step, episodes in eval_states.items():
        for i, record in enumerate(episodes):
            key = f"step{step}_episode{i}"
            if not isinstance(record, dict):
                record = {"states": record}
            arrays[key] = record["states"]
            arrays.update({f"{key}_{name}": record[name] for name in ("actions", "h_norms") if name in record})
    write_npz(path, arrays)


def multinorm_value_curve(q: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(raw, normalised) values of ``q`` over MultiNormEnv's VALUE_GRID (``envs.value_curve``: the paper's
    value monitoring). The project's ``envs`` package is imported here, where a run needs it."""
    from envs import VALUE_GRID, value_curve

    return value_curve(q, VALUE_GRID)


def write_value_curves(path: str, curves: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
    """value_curves.npz, atomically: ``grid`` (G,), MultiNormEnv's VALUE_GRID, ``steps`` (E,), ``raw`` and
    ``normalised`` (E, G) from ``curves`` = {evaluation step: ``multinorm_value_curve`` of that step}."""
    from envs import VALUE_GRID

    steps = sorted(curves)
    write_npz(path, {"grid": np.asarray(VALUE_GRID), "steps": np.array(steps, dtype=np.int64),
                     "raw": np.stack([curves[k][0] for k in steps]),
                     "normalised": np.stack([curves[k][1] for k in steps])})


def snapshot_envs(vector_env) -> dict:
    """Everything needed to continue the vector env exactly: the pickled wrappers and sub-envs, plus
    each MuJoCo sub-env's full integration state and RNG (pickling a MuJoCo env rebuilds it fresh)."""
    import mujoco

    shallow = copy.copy(vector_env)
    shallow.env_fns = None  # closures over the hypothesis model: not needed after construction
    physics = []
    for env in vector_env.envs:
        sim = env.unwrapped
        if isinstance(getattr(sim, "data", None), mujoco.MjData):
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            state = np.empty(mujoco.mj_stateSize(sim.model, spec))
            mujoco.mj_getState(sim.model, sim.data, state, spec)
            physics.append((state, sim.np_random.bit_generator.state))
        else:
            physics.append(None)
    return {"pickled": cloudpickle.dumps(shallow), "mujoco": physics}


def restore_envs(snapshot: dict, model=None):
    """The vector env of ``snapshot_envs``; ``model`` goes back into every hypothesis wrapper
    (a pickled HypothesisObservationWrapper drops its model)."""
    import mujoco

    vector_env = cloudpickle.loads(snapshot["pickled"])
    for env, saved in zip(vector_env.envs, snapshot["mujoco"], strict=True):
        if saved is not None:
            sim = env.unwrapped
            mujoco.mj_setState(sim.model, sim.data, saved[0], mujoco.mjtState.mjSTATE_INTEGRATION)
            sim.np_random.bit_generator.state = saved[1]
        if model is not None:
            env.set_wrapper_attr("model", model)
    return vector_env
