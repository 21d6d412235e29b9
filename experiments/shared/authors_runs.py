"""The authors' published runs (experiments/reference/authors/, see its README) loaded into the structures
that our own results load into, so that one table and figure code serves both:

* ``mujoco_runs()``: {env: {variant: {seed: (steps, returns)}}}, as ``runs.sweep_curves`` returns;
* ``offline_runs()``: {dataset id: {method: {seed: (steps, normalised scores)}}}, our method names;
* ``case_study_runs()``: {(agent, scheme): [run dict]}, as ``case_study.runs.load_results`` returns.

Their env ids stay theirs (HalfCheetah-v3, Reacher-v2, ...); ``task()`` gives the task both names share,
``authors_task()`` their runs beside one of ours (offline.grid.authors_dataset: their dataset beside one of ours).
"""

from __future__ import annotations

import csv
import gzip
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).resolve().parents[1] / "reference" / "authors"
SOURCE = "github.com/nbtpj/ALH, results/ at commit 3c9d811"
PAPER_STEPS = 1_000_000  # the budget of the paper's MuJoCo and offline tables
CASE_STUDY_STEPS = 2_000_000
# MBPO ran on truncated-observation versions of Ant and Humanoid; the paper's Table 1 reports them as those tasks.
MBPO_TASKS = {"AntTruncatedObs-v3": "Ant-v3", "HumanoidTruncatedObs-v3": "Humanoid-v3"}
# Their offline method names -> ours (offline.grid.OFFLINE_METHODS).
OFFLINE_NAMES = {"alh+bc": "alh-bc", "alh": "alh", "td3+bc": "td3-bc", "bc": "bc"}
# Their value curves run over s = -1 ... 601; ours over 0 ... 600.
VALUE_GRID = np.arange(-1.0, 602.0)


def task(env_id: str) -> str:
    """The task an env id names, whatever its version: 'HalfCheetah-v4' and 'HalfCheetah-v3' -> 'HalfCheetah'."""
    return env_id.rsplit("-v", 1)[0]


def authors_task(env: str, authors: dict | None) -> str | None:
    """The env id of the authors' runs on the same task as our ``env`` (HalfCheetah-v4 -> HalfCheetah-v3)."""
    return next((e for e in (authors or {}) if task(e) == task(env)), None)


def read_rows(name: str) -> list[dict[str, str]]:
    """The rows of one reference file (``name`` without .csv.gz)."""
    path = REFERENCE / f"{name}.csv.gz"
    if not path.is_file():
        raise SystemExit(f"authors_runs: error: {path} is missing; it ships with the repository (git checkout it)")
    with gzip.open(path, "rt", newline="") as f:
        return list(csv.DictReader(f))


def as_curves(grouped) -> dict:
    """{a: {b: {seed: [(step, value)]}}} -> {a: {b: {seed: (steps, values)}}}, steps ascending."""
    out: dict = {}
    for a, per_a in grouped.items():
        out[a] = {}
        for b, per_b in per_a.items():
            out[a][b] = {}
            for seed, points in sorted(per_b.items()):
                points.sort()
                out[a][b][seed] = (np.array([s for s, _ in points]), np.array([v for _, v in points]))
    return out


def mujoco_runs(max_step: int = PAPER_STEPS) -> dict[str, dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]]:
    """{their env id: {variant: {seed: (steps, returns)}}} up to ``max_step``; variants are named as ours
    (td3-plain, td3-alh-g, ..., ddpg-alh-a, the td3 ablations) plus their baselines ppo and mbpo."""
    grouped: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for row in read_rows("mujoco"):
        step, env, agent = int(row["step"]), row["env"], row["agent"]
        if step > max_step or (agent == "mbpo" and env.startswith("HumanoidTruncatedObs-v2")):
            continue
        grouped[MBPO_TASKS.get(env, env) if agent == "mbpo" else env][agent][int(row["seed"])].append(
            (step, float(row["eval_return"])))
    return as_curves(grouped)


def offline_dataset_id(name: str) -> str:
    """Their 'halfcheetah-medium-v2' as an id in our 'namespace/env/name-vN' form: 'd4rl/halfcheetah/medium-v2'."""
    env, rest = name.split("-", 1)
    return f"d4rl/{env}/{rest}"


def offline_method(name: str) -> str:
    """Their 'alh+bc-no-detach' -> our 'alh-bc-no-detach'."""
    base, sep, ablation = name.partition("-no-")
    return OFFLINE_NAMES[base] + (f"-no-{ablation}" if sep else "")


def offline_runs() -> dict[str, dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]]:
    """{dataset id (d4rl/<env>/<quality>-v2): {our method name: {seed: (gradient steps, normalised scores)}}}."""
    grouped: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for row in read_rows("offline"):
        grouped[offline_dataset_id(row["dataset"])][offline_method(row["method"])][int(row["seed"])].append(
            (int(row["step"]), float(row["normalized_score"])))
    return as_curves(grouped)


def _float(text: str) -> float:
    return float(text) if text != "" else math.nan


def case_study_runs() -> dict[tuple[str, str], list[dict]]:
    """{(agent, scheme): [one dict per seed]} with the keys of case_study.runs.load_results's runs: seed, steps,
    returns (NaN where theirs is missing), near ({step: fraction of evaluation states near 480}), values ({step:
    normalised value curve}, at the steps their value file has), value_grid, value_peak ({step: s where the
    value curve peaks}, every evaluation), wall_s (None: not timed), states (None: only histograms exist)."""
    per_run: dict = defaultdict(lambda: {"points": [], "values": {}})
    for row in read_rows("case_study"):
        run = per_run[(row["agent"], row["scheme"], int(row["seed"]))]
        run["points"].append((int(row["step"]), _float(row["eval_return"]), float(row["near_480"]),
                              float(row["value_argmax_state"])))
    for row in read_rows("case_study_values"):
        curve = np.array([float(row[f"s_{s}"]) for s in VALUE_GRID.astype(int)])
        per_run[(row["agent"], row["scheme"], int(row["seed"]))]["values"][int(row["step"])] = curve
    runs: dict = defaultdict(list)
    for (agent, scheme, seed), run in sorted(per_run.items()):
        points = sorted(run["points"])
        runs[(agent, scheme)].append({
            "seed": seed, "steps": np.array([p[0] for p in points]), "returns": np.array([p[1] for p in points]),
            "near": {p[0]: p[2] for p in points}, "value_peak": {p[0]: p[3] for p in points},
            "values": run["values"], "value_grid": VALUE_GRID, "wall_s": None, "states": None, "stopped": None})
    return dict(runs)
