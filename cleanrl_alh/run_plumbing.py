"""The run plumbing every agent script shares, in one place as CleanRL keeps its buffers and evals in cleanrl_utils,
so that each script holds its algorithm and little else:

* flag checks that end in one sentence (``ConfigError``), the rules the scripts' flags share, environment ids;
* the input maps (--scale-bounded-obs, --normalize-obs, --hypothesis-input-scale: cleanrl_alh/obs_maps.py),
  and fixing --normalize-obs's statistics when training starts;
* the replay buffer and the evaluation episodes of the online scripts;
* ``Run``: a run's folder (fresh, or the one of the checkpoint it resumes), its TensorBoard writer and progress bar,
  and what it writes along the way (eval.csv, eval_states.npz, value_curves.npz, checkpoint.pt, the model file),
  every file atomically and every failed write one sentence (``OutputError``);
* --evaluate-checkpoint of a model file, and the command line (tyro; --resume PATH alone; one-sentence errors).

Nothing here knows the updates of TD3, DDPG or SAC, nor how hypotheses are made: those are the scripts' and
alh_wrappers'.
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
import time
import uuid
from collections.abc import Callable, Iterable, Iterator

import cloudpickle
import gymnasium as gym
import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from cleanrl_alh.obs_maps import (  # noqa: F401  (the scripts import the input maps from here)
    BoundedObsScaling,
    HypothesisInput,
    ObsNormalization,
    hypothesis_input,
    obs_map,
    obs_scaling,
)


class ConfigError(ValueError):
    """A flag or input that cannot work; the scripts print it as one sentence and exit."""


class OutputError(RuntimeError):
    """An output that cannot be written (the run folder, a result file, a checkpoint, a model file): its path and
    the cause, in one sentence."""


def _cause(error: OSError) -> str:
    if isinstance(error, FileExistsError):  # makedirs of a folder whose name a file holds
        return "a file stands where the folder should be"
    return error.strerror or type(error).__name__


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
    if args.save_model and args.total_timesteps <= getattr(args, "learning_starts", 0):
        raise ConfigError(f"--total-timesteps ({args.total_timesteps}) must be above --learning-starts "
                          f"({args.learning_starts}) with --save-model: no gradient update would happen, so the "
                          "saved model would be untrained.")


def finite_non_negative(x) -> bool:
    return math.isfinite(x) and x >= 0


# The rules of the numeric flags that every script with hypotheses has (a test walks each script's rules).
HYPOTHESIS_RULES = {
    "hypothesis_dim": (positive, "positive"),
    "hypothesis_hidden_dim": (positive, "positive"),
    "hypothesis_learning_rate": (positive, "positive"),
    "h0_learning_rate": (positive, "positive"),
    "delta_mem": (positive, "positive"),
    "mini_batch_size": (positive, "positive"),
    "sigma": (finite_non_negative, "a finite non-negative number"),
    "hypothesis_noise_scale": (finite_non_negative, "a finite non-negative number"),
}
RUN_RULES = {
    "eval_frequency": (positive, "positive"),
    "eval_episodes": (positive, "positive"),
    "log_frequency": (positive, "positive"),
    "checkpoint_frequency": (non_negative, "non-negative (0: no checkpoints)"),
    "torch_threads": (non_negative, "non-negative (0: torch's default)"),
}
# Every learner's (online and offline); each script adds its own (learning rates, noise, delays).
LEARNER_RULES = {
    "seed": NUMPY_SEED,
    "total_timesteps": (positive, "positive"),
    "gamma": (lambda x: 0 <= x <= 1, "in [0, 1]"),
    "tau": (lambda x: 0 < x <= 1, "in (0, 1]"),
    "batch_size": (positive, "positive"),
    "hidden_dim": (positive, "positive"),
    **HYPOTHESIS_RULES,
    **RUN_RULES,
}
# The online scripts' shared ones: a replay buffer that fills from the environment.
ONLINE_RULES = {
    **LEARNER_RULES,
    "buffer_size": (positive, "positive"),
    "learning_starts": (non_negative, "non-negative"),
}
# Flags that may differ between a checkpoint and the run that resumes it: run control, and outputs that change
# no number of the run (evaluation draws no random numbers; value curves only read the critics).
RUN_CONTROL_FIELDS = {"total_timesteps", "resume", "checkpoint_frequency", "track", "wandb_project_name",
                      "wandb_entity", "progress", "evaluate_checkpoint", "torch_threads", "cuda", "runs_dir",
                      "exp_name", "save_model", "save_eval_states", "save_value_curves", "eval_episodes",
                      "log_frequency"}
# The online scripts' ALH-only switches, refused beside --no-hypothesis (the sizes and rates of the hypothesis
# model are not: a grid may pass one set of them to every agent, and a plain agent builds no model to use them).
ALH_SWITCHES = ["adaptive", "detach", "localization", "adaptation", "authors_rollout", "hypothesis_input_scale"]


def mini_batch_size(args) -> int:
    """B_mini: --mini-batch-size, or half the batch."""
    return args.batch_size // 2 if args.mini_batch_size is None else args.mini_batch_size


def check_mini_batch(args) -> None:
    b_mini = mini_batch_size(args)
    if not 1 <= b_mini <= args.batch_size:
        raise ConfigError(f"--mini-batch-size must be in [1, --batch-size = {args.batch_size}], got {b_mini}.")
    if args.batch_size < 3:
        raise ConfigError("--batch-size must be at least 3 with hypotheses (the weak model splits the batch).")


def check_online_args(args, rules: dict) -> None:
    """The checks every online script makes of its flags before anything is built: each numeric flag against
    ``rules``, ALH-only switches, the budget, batch and buffer sizes, the env id, the MultiNormEnv-only flags and
    the optional packages that flags need."""
    check_ranges(args, rules)
    check_alh_only(args, ALH_SWITCHES)
    check_budget(args)
    if args.learning_starts < args.batch_size:
        raise ConfigError(f"--learning-starts ({args.learning_starts}) must be at least --batch-size "
                          f"({args.batch_size}): the first update samples a full batch.")
    if args.buffer_size < args.batch_size:
        raise ConfigError(f"--buffer-size ({args.buffer_size}) must be at least --batch-size ({args.batch_size}).")
    if args.hypothesis:
        check_mini_batch(args)
    env_spec(args.env_id)  # an unknown id, or a module:id whose module does not import: one sentence
    for name in ("bias_scheme", "save_value_curves"):
        if getattr(args, name) and not is_multinorm(args.env_id):
            raise ConfigError(f"{flag(name)} only applies to MultiNormEnv-v0, not {args.env_id!r}.")
    if args.capture_video:
        try:
            import moviepy  # noqa: F401
        except ImportError:
            raise ConfigError("--capture-video needs moviepy: pip install 'cleanrl-alh[video]'.") from None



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




def check_env_spaces(env_id: str, env_kwargs: dict, learner: str) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """The observation and action spaces of ``env_id``, made once to look: a one-sentence ConfigError for an env
    that cannot be made, an action space that is not a Box (``learner``, e.g. "TD3", names who needs one), or an
    observation space that is not a flat Box."""
    env_spec(env_id)  # registers what gym.make needs (MultiNormEnv-v0, a module:id's module)
    try:
        probe = gym.make(env_id, **env_kwargs)
    except Exception as e:
        raise ConfigError(f"cannot make environment {env_id!r}: {e}") from None
    obs_space, act_space = probe.observation_space, probe.action_space
    probe.close()
    if not isinstance(act_space, gym.spaces.Box):
        raise ConfigError(f"{env_id} has a {type(act_space).__name__} action space; {learner} needs a continuous "
                          "(Box) action space.")
    if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
        raise ConfigError(f"{env_id} has observation space {obs_space}; this script needs a flat Box.")
    return obs_space, act_space


def bias_scheme_kwargs(args) -> dict:
    """gym.make's kwargs for training episodes: under MultiNormEnv's --bias-scheme they start in U(200, 260)."""
    return {"init_range": (200.0, 260.0)} if args.bias_scheme else {}


def bias_scheme_eval_options(args) -> dict | None:
    """reset's options for evaluation episodes: under --bias-scheme they still start from U(0, 600)."""
    return {"init_range": (0.0, 600.0)} if args.bias_scheme else None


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
                torch.save(obj, f)
        os.replace(tmp, path)
    except BaseException as e:
        os.unlink(tmp)
        if isinstance(e, OSError) or isinstance(e.__cause__, OSError):  # torch.save wraps the OSError it meets
            os_error = e if isinstance(e, OSError) else e.__cause__
            raise OutputError(f"cannot write {path!r} ({_cause(os_error)}); the file that was there before, if any, "
                              "is kept.") from None
        raise


def check_writable(folder: str) -> None:
    """Create ``folder`` and write a file in it, before a run spends any time: an OutputError naming the folder and
    the cause when it cannot be written."""
    try:
        os.makedirs(folder, exist_ok=True)
        probe = os.path.join(folder, f".write-test-{os.getpid()}-{uuid.uuid4().hex}")
        with open(probe, "wb"):
            pass
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"cannot write into the run folder {folder!r} ({_cause(e)}); pick another "
                          "--runs-dir.") from None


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


class _SnapshotUnpickler(pickle.Unpickler):
    """cloudpickle's loads, reading the classes that checkpoints from before this module's name (run_files) name."""

    def find_class(self, module, name):
        return super().find_class("cleanrl_alh.run_plumbing" if module == "cleanrl_alh.run_files" else module, name)


def restore_envs(snapshot: dict, model=None, scaling: BoundedObsScaling | None = None,
                 hyp_input: HypothesisInput | None = None):
    """The vector env of ``snapshot_envs``; ``model`` goes back into every hypothesis wrapper
    (a pickled HypothesisObservationWrapper drops its model), and with --normalize-obs the run's own
    ObsNormalization (``scaling``) and hypothesis input map into the wrappers that hold pickled copies of them, so
    that statistics fitted after the snapshot reach the envs."""
    import mujoco

    vector_env = _SnapshotUnpickler(io.BytesIO(snapshot["pickled"])).load()
    for env, saved in zip(vector_env.envs, snapshot["mujoco"], strict=True):
        if saved is not None:
            sim = env.unwrapped
            mujoco.mj_setState(sim.model, sim.data, saved[0], mujoco.mjtState.mjSTATE_INTEGRATION)
            sim.np_random.bit_generator.state = saved[1]
        if model is not None:
            env.set_wrapper_attr("model", model)
        if isinstance(scaling, ObsNormalization):
            env.set_wrapper_attr("func", scaling)  # the TransformObservation of ObsNormalization.wrap
            if model is not None:
                env.set_wrapper_attr("hypothesis_input", hyp_input)
    return vector_env


class ReplayBuffer:
    """Preallocated on the training device: adding and sampling never allocate on the host. It stores the
    env's states without h' (scaled with --scale-bounded-obs); the hypotheses for training come from
    localization. A row holds a whole transition, its fields side by side, so that adding is one write and
    sampling one gather (the fields are views of it)."""

    def __init__(self, capacity, obs_dim, action_dim, device):
        self.capacity, self.pos, self.size = capacity, 0, 0
        self.fields = {"obs": obs_dim, "actions": action_dim, "rewards": 1, "next_obs": obs_dim, "dones": 1}
        self.columns, width = {}, 0
        for name, dim in self.fields.items():
            self.columns[name], width = slice(width, width + dim), width + dim
        self.rows = torch.zeros((capacity, width), dtype=torch.float32, device=device)

    def add(self, **rows):
        n = len(rows["obs"])
        idx = (self.pos + np.arange(n)) % self.capacity
        row = np.concatenate([np.asarray(rows[name], np.float32).reshape(n, -1) for name in self.fields], axis=1)
        self.rows[idx] = torch.as_tensor(row, device=self.rows.device)
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size):
        idx = torch.randint(self.size, (batch_size,), device=self.rows.device)
        batch = self.rows[idx]
        return {name: batch[:, columns] for name, columns in self.columns.items()}

    def state_dict(self):
        return {"pos": self.pos, "size": self.size,
                # clone: a field's columns come out contiguous, without the rest of the preallocated rows
                "data": {name: self.rows[: self.size, self.columns[name]].cpu().clone() for name in self.fields}}

    def load_state_dict(self, state):
        self.pos, self.size = state["pos"], state["size"]
        for name, tensor in state["data"].items():
            self.rows[: self.size, self.columns[name]] = tensor.to(self.rows.device)


def evaluation_episodes(env: gym.Env, act: Callable, n_episodes: int, seed: int, options: dict | None = None,
                        capture_states: bool = False, scaling: BoundedObsScaling | None = None):
    """Episodes of the policy ``act(s, h')`` (numpy in, the action to execute out; h' is None without hypotheses) in
    ``env``, reset with the seeds seed, seed + 1, ... and ``options``; the observations of a
    HypothesisObservationWrapper are split into s and h'. ``env`` is closed at the end.

    Returns (returns, episodes, last h'): with ``capture_states``, one record per episode of its raw states (mapped
    back with ``scaling``, the run's --scale-bounded-obs map), executed actions and the norms of the h' each action
    was chosen with (write_eval_states' "states", "actions", "h_norms"), else None per episode."""
    raw = (lambda x: x) if scaling is None else scaling.raw
    split = env.split if isinstance(env, HypothesisObservationWrapper) else (lambda o: (o, None))
    returns, episodes, last_h = [], [], None
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode, options=options)
        s, h = split(obs)
        done, episode_return = False, 0.0
        trace = {"states": [raw(s)], "actions": [], "h_norms": []}
        while not done:
            action = act(s, h)
            if capture_states:
                trace["actions"].append(action)
                if h is not None:
                    trace["h_norms"].append(np.linalg.norm(h))
            obs, reward, terminated, truncated, _ = env.step(action)
            s, h = split(obs)
            episode_return += float(reward)
            trace["states"].append(raw(s))
            done = terminated or truncated
        returns.append(episode_return)
        episodes.append({k: np.stack(v) for k, v in trace.items() if v} if capture_states else None)
        if h is not None:
            last_h = h.copy()
    env.close()
    return returns, episodes, last_h


def evaluate_actor(make_env: Callable, actor: torch.nn.Module, model: HypothesisModel | None, args, device,
                   eval_seed: int, capture_states: bool = False, scaling: BoundedObsScaling | None = None,
                   hypothesis_input: HypothesisInput | None = None, act: Callable | None = None, clip: bool = True):
    """An online script's evaluation: deterministic episodes (``evaluation_episodes``) of ``actor`` in a fresh env of
    the script's ``make_env``, whose h' starts at the live h_0 in every episode (in the first one only with
    --authors-rollout) and adapts after each step unless --no-adaptation; under --bias-scheme from U(0, 600).
    ``act(s, h)`` (default: ``actor`` itself) gives the actions of a batch of states, clipped to the action space's
    bounds unless ``clip`` is False; ``scaling`` and ``hypothesis_input``: the run's maps, or None."""
    env = make_env(args.env_id, eval_seed, 0, False, "", model, adaptive=args.adaptation,
                   reset_hypothesis=not args.authors_rollout, scaling=scaling, hypothesis_input=hypothesis_input)()
    low, high, act = env.action_space.low, env.action_space.high, act or actor

    @torch.no_grad()
    def policy(s, h):
        s = torch.as_tensor(s, dtype=torch.float32, device=device).unsqueeze(0)
        h = None if h is None else torch.as_tensor(h, device=device).unsqueeze(0)
        action = act(s, h)[0].cpu().numpy()
        return action.clip(low, high) if clip else action

    actor.eval()
    results = evaluation_episodes(env, policy, args.eval_episodes, eval_seed, bias_scheme_eval_options(args),
                                  capture_states, scaling)
    actor.train()
    return results


def value_reader(q: Callable, h: torch.Tensor | None, device, scaling: BoundedObsScaling | None = None) -> Callable:
    """``q(s, a, h)`` (tensors) as a function of numpy raw states and actions, without gradients: what a value curve
    reads. ``h``: one hypothesis given to every row, or None; ``scaling``: the run's --scale-bounded-obs map, applied
    to the states first, or None."""
    def values(s, a):
        with torch.no_grad():
            s = s if scaling is None else scaling(s)
            s, a = (torch.as_tensor(x, dtype=torch.float32, device=device) for x in (s, a))
            hs = None if h is None else h.to(device).reshape(1, -1).expand(len(s), -1)
            return q(s, a, hs).cpu().numpy()
    return values


class Run:
    """One training run of an agent script: its folder and TensorBoard writer, the checkpoint it resumes (if any),
    and everything it writes along the way, each file atomically.

    A fresh run lives in ``--runs-dir/name``; with --resume, the run goes on in the folder that holds the checkpoint,
    wherever that folder was moved, under its own name, after its algorithm flags were checked against the file's
    (``check_same_flags``). The folder is checked writable before anything trains. What the run carries from one
    checkpoint to the next lives here: ``eval_rows``, ``eval_states``, ``value_curves`` and ``last_eval_h`` (the h'
    the last evaluation ended with). In the training loop::

        for global_step in run.steps():
            ...
            if run.evaluation_due(global_step):
                run.record_evaluation(global_step + 1, *evaluate(...))
            if run.checkpoint_due(global_step):
                run.save_checkpoint(global_step + 1, {**networks(), ...}, device, losses)
        run.finish(networks())
    """

    def __init__(self, args, script: str, name: str, required: Iterable[str] = ("args", "actor", "step", "envs"),
                 monitor_gym: bool = True):
        self.args, self.script = args, script
        self.checkpoint = None
        if args.resume:
            self.checkpoint = load_checkpoint(args.resume, script, required=required, trusted=True)
            check_same_flags(args, self.checkpoint["args"], RUN_CONTROL_FIELDS)
            check_budget(args, self.checkpoint["step"])
            self.name, self.dir = self.checkpoint["run_name"], os.path.dirname(os.path.abspath(args.resume))
        else:
            self.name, self.dir = name, os.path.join(args.runs_dir, name)
        check_writable(self.dir)
        saved = self.checkpoint or {}
        self.start_step = saved.get("step", 0)
        self.eval_rows, self.eval_states = saved.get("eval_rows", []), saved.get("eval_states", {})
        self.value_curves, self.last_eval_h = saved.get("value_curves", {}), saved.get("last_eval_h")
        if args.track:
            try:
                import wandb
            except ImportError:
                raise ConfigError("--track needs wandb: pip install 'cleanrl-alh[tracking]'.") from None
            wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                       config=vars(args), name=self.name, monitor_gym=monitor_gym, save_code=True)
        self.writer = open_writer(self.dir, args, None if self.checkpoint is None else self.start_step)
        self.progress = None

    def steps(self) -> Iterator[int]:
        """The steps left to train, ``range(start step, --total-timesteps)``. After the loop body of every
        --log-frequency-th step: the steps per second to TensorBoard and the progress bar."""
        args = self.args
        self.progress = tqdm(total=args.total_timesteps, initial=self.start_step, disable=not args.progress,
                             dynamic_ncols=True, file=sys.stdout)
        start_time = time.time()
        try:
            for global_step in range(self.start_step, args.total_timesteps):
                yield global_step
                if (global_step + 1) % args.log_frequency == 0:
                    sps = int((global_step + 1 - self.start_step) / (time.time() - start_time))
                    self.writer.add_scalar("charts/SPS", sps, global_step)
                    latest = f"{np.mean(self.eval_rows[-1]['returns']):.2f}" if self.eval_rows else "-"
                    self.progress.set_postfix(SPS=sps, eval=latest)
                    self.progress.update(args.log_frequency)
        finally:
            self.progress.close()

    def log_episodes(self, infos: dict, global_step: int) -> None:
        """The return and length of every training episode that ended at this step, to TensorBoard."""
        if "final_info" in infos:
            final = infos["final_info"]
            for i in np.flatnonzero(final.get("_episode", [])):
                self.writer.add_scalar("charts/episodic_return", final["episode"]["r"][i], global_step)
                self.writer.add_scalar("charts/episodic_length", final["episode"]["l"][i], global_step)

    def log_losses(self, losses: dict[str, torch.Tensor], global_step: int, prefix: str = "losses") -> None:
        """Each loss (a scalar tensor) as ``prefix/name`` to TensorBoard: the only host synchronisations."""
        for name, value in losses.items():
            self.writer.add_scalar(f"{prefix}/{name}", value.item(), global_step)

    def evaluation_due(self, global_step: int) -> bool:
        return (global_step + 1) % self.args.eval_frequency == 0

    def record_evaluation(self, step: int, returns: list[float], episodes: list | None = None, last_h=None,
                          value_of: Callable | None = None, score: Callable[[float], float] | None = None) -> None:
        """One evaluation after ``step`` steps: TensorBoard, eval.csv (with ``score``, a normalised score of a
        return, its columns too), the progress line; with --save-eval-states the ``episodes`` into eval_states.npz;
        with --save-value-curves the critics' value curve, ``value_of(h')`` being their q(s, a) given the h' the
        evaluation left (``last_h``, kept as ``last_eval_h``), into value_curves.npz."""
        args = self.args
        if last_h is not None:  # a tensor: the model file holds tensors only (weights_only=True loads it)
            self.last_eval_h = torch.as_tensor(last_h)
        self.eval_rows.append({"step": step, "returns": returns})
        self.writer.add_scalar("eval/episodic_return", np.mean(returns), step - 1)
        self.writer.add_scalar("eval/episodic_return_std", np.std(returns), step - 1)
        line = f"step={step} eval_return={np.mean(returns):.2f} +- {np.std(returns):.2f}"
        if score is not None:
            normalized = float(np.mean([score(x) for x in returns]))
            self.writer.add_scalar("eval/normalized_score", normalized, step - 1)
            line += f" normalized_score={normalized:.2f}"
        write_eval_csv(os.path.join(self.dir, "eval.csv"), self.eval_rows, score=score)
        if getattr(args, "save_eval_states", False):
            self.eval_states[step] = episodes
            write_eval_states(os.path.join(self.dir, "eval_states.npz"), self.eval_states)
        if getattr(args, "save_value_curves", False):  # reads the critics only: no random numbers, nothing else changes
            self.value_curves[step] = multinorm_value_curve(value_of(self.last_eval_h))
            write_value_curves(os.path.join(self.dir, "value_curves.npz"), self.value_curves)
        (self.progress.write if self.progress is not None else print)(line)

    def checkpoint_due(self, global_step: int) -> bool:
        return bool(self.args.checkpoint_frequency) and (global_step + 1) % self.args.checkpoint_frequency == 0

    def model_state(self, networks: dict) -> dict:
        """The model file of ``networks`` (state dicts and tensors): with the script, its flags and the run's name."""
        return {"script": self.script, "args": dataclasses.asdict(self.args), "run_name": self.name, **networks}

    def save_checkpoint(self, step: int, state: dict, device: torch.device,
                        losses: dict[str, torch.Tensor] | None = None) -> None:
        """checkpoint.pt after ``step`` steps: ``state`` (networks, optimisers, replay buffer, envs, ...) with what
        the run carries and every random generator's state. Non-finite ``losses`` stop the run first, so that the
        checkpoint before them is kept."""
        if losses:
            check_finite(losses, step - 1, self.dir)
        save_atomically({**self.model_state(state), "step": step, "eval_rows": self.eval_rows,
                         "eval_states": self.eval_states, "value_curves": self.value_curves,
                         "rng": rng_state(device)}, os.path.join(self.dir, "checkpoint.pt"))

    def resume_training(self, envs, replay_buffer: ReplayBuffer, model: HypothesisModel | None, device,
                        scaling: BoundedObsScaling | None = None, hyp_input: HypothesisInput | None = None):
        """Put the checkpoint's replay buffer, hypothesis model (with its optimisers), --normalize-obs statistics
        (into ``scaling``), envs and random generators back; returns (envs, obs) to go on with. The networks and
        their optimisers are the script's to load."""
        saved = self.checkpoint
        replay_buffer.load_state_dict(saved["replay_buffer"])
        load_hypothesis_checkpoint(model, saved)
        if isinstance(scaling, ObsNormalization):
            scaling.load_state_dict(saved["obs_normalization"])
        envs.close()
        envs = restore_envs(saved["envs"], model, scaling, hyp_input)
        set_rng_state(saved["rng"], device)
        return envs, saved["obs"]

    def fit_obs_normalization(self, normalization: ObsNormalization, replay_buffer: ReplayBuffer,
                              obs: np.ndarray) -> np.ndarray:
        """--normalize-obs when training starts: fix the statistics to those of the buffer's states (the warm-up's),
        standardise the states already stored (obs and next_obs) in place, record the statistics in
        obs_normalization.json and say so (and which dimensions did not vary); returns the current observations
        standardised (their first |s| columns: an ALH observation's h' stays as it is)."""
        rows, columns = replay_buffer.rows[: replay_buffer.size], replay_buffer.columns
        flat = normalization.fit(rows[:, columns["obs"]].cpu().numpy())
        for name in ("obs", "next_obs"):
            rows[:, columns[name]] = normalization.standardise(rows[:, columns[name]])
        obs = obs.copy()
        dim = len(normalization.centre)
        obs[:, :dim] = BoundedObsScaling.__call__(normalization, obs[:, :dim])
        path = os.path.join(self.dir, "obs_normalization.json")
        record = {"step": replay_buffer.size, "mean": normalization.centre.tolist(),
                  "std": normalization.half_range.tolist(), "constant_dims": flat}
        save_atomically(json.dumps(record, indent=1).encode(), path)
        line = f"--normalize-obs: the mean and std of {replay_buffer.size} warm-up states are fixed ({path})"
        if flat:
            line += f"; dimensions {flat} did not vary (std < {normalization.MIN_STD}): centred, not scaled"
        (self.progress.write if self.progress is not None else print)(line)
        return obs

    def finish(self, networks: dict) -> None:
        """With --save-model, the model file of ``networks``; then the writer is closed."""
        if self.args.save_model:
            model_path = os.path.join(self.dir, f"{self.args.exp_name}.cleanrl_model")
            save_atomically(self.model_state(networks), model_path)
            print(f"model saved to {model_path}")
        self.writer.close()


def hypothesis_checkpoint(model: HypothesisModel | None) -> dict:
    """A checkpoint's entries for the hypothesis model: its parameters and its two optimisers' states."""
    if model is None:
        return {}
    return {"hypothesis_model": model.state_dict(), "hypothesis_optimizers": model.optimizer_state_dict()}


def load_hypothesis_checkpoint(model: HypothesisModel | None, saved: dict) -> None:
    """Inverse of ``hypothesis_checkpoint``, on ``model`` (None: nothing to load)."""
    if model is None:
        return
    model.load_state_dict(saved["hypothesis_model"])  # the layout of older checkpoints carries the optimisers
    if "hypothesis_optimizers" in saved:
        model.load_optimizer_state_dict(saved["hypothesis_optimizers"])


def training_device(args) -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")


def evaluate_model_file(args, args_class, script: str, learner: str, build_actor: Callable, evaluate: Callable):
    """--evaluate-checkpoint of an online script: load the model file (tensors only, weights_only=True), rebuild
    the actor (``build_actor(saved args, |s|, action space, device)``) and the hypothesis model from the file's
    own flags, run ``evaluate`` over --eval-episodes (with --no-adaptation: h_0 fixed) and print mean and std
    return; returns the returns."""
    path = args.evaluate_checkpoint
    ckpt = load_checkpoint(path, script)
    saved = saved_args(args_class, ckpt, eval_episodes=args.eval_episodes, adaptation=args.adaptation, seed=args.seed,
                       evaluate_checkpoint=path)
    device = training_device(args)
    obs_space, action_space = check_env_spaces(saved.env_id, bias_scheme_kwargs(saved), learner)
    obs_dim = obs_space.shape[0]
    actor = build_actor(saved, obs_dim, action_space, device)
    model = None
    if saved.hypothesis:
        model = HypothesisModel(obs_dim, action_space.shape[0], hypothesis_dim=saved.hypothesis_dim,
                                hidden_dim=saved.hypothesis_hidden_dim).to(device)
    load_weights(path, script, ckpt, {"actor": actor, "hypothesis_model": model})
    scaling = obs_map(obs_space, saved.scale_bounded_obs, saved.normalize_obs, ckpt.get("obs_normalization"))
    returns = evaluate(actor, model, saved, device, args.seed + 200_000, scaling=scaling,
                       hypothesis_input=hypothesis_input(obs_space, saved.scale_bounded_obs,
                                                         saved.hypothesis_input_scale, scaling))[0]
    print(f"{path}: {saved.env_id}, {len(returns)} episodes, {evaluation_mode(model, saved.adaptation)}: "
          f"mean return {np.mean(returns):.2f} +- {np.std(returns):.2f}")
    return returns


def evaluation_mode(model: HypothesisModel | None, adaptation: bool) -> str:
    return "no hypothesis" if model is None else ("adaptive h'" if adaptation else "fixed h_0")


def run_command_line(args_class, script: str, main: Callable, evaluate_checkpoint: Callable) -> None:
    """What ``python <script>.py ...`` does: the flags (beside --resume PATH, the checkpoint's own), then training,
    or with --evaluate-checkpoint an evaluation. A ConfigError, an OutputError or a non-finite loss ends the process
    with one sentence, never a traceback."""
    try:
        args = parse_command_line(args_class, script)
        (evaluate_checkpoint if args.evaluate_checkpoint else main)(args)
    except (ConfigError, OutputError, FloatingPointError) as error:
        raise SystemExit(f"{script}.py: error: {error}") from None
