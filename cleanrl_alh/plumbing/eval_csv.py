"""eval.csv, defined once: its name and columns, the writer the agent scripts use and the readers every report uses.

One line per evaluation: ``step`` (environment steps trained so far), ``mean`` and ``std`` of the episodes'
returns, for an offline run ``score_mean`` and ``score_std`` (the D4RL-normalised scores of the same episodes),
then ``return_0``, ``return_1``, ... (every episode's return). Readers go by column name, never by position.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cleanrl_alh.plumbing.files import save_atomically

EVAL_CSV = "eval.csv"
STEP, RETURN, RETURN_STD = "step", "mean", "std"
SCORE, SCORE_STD = "score_mean", "score_std"
EPISODE_RETURN = "return_{}"  # .format(i): the i-th episode's return


def write_eval_csv(path: str, rows: list[dict], score: Callable[[float], float] | None = None) -> None:
    """eval.csv of ``rows`` ({"step": int, "returns": list of episode returns} per evaluation), atomically. With
    ``score`` (a normalised score of a return), the score columns too."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    n = max(len(r["returns"]) for r in rows)
    extra = [SCORE, SCORE_STD] if score is not None else []
    writer.writerow([STEP, RETURN, RETURN_STD, *extra] + [EPISODE_RETURN.format(i) for i in range(n)])
    for r in rows:
        cells = [r["step"], f"{np.mean(r['returns']):.6f}", f"{np.std(r['returns']):.6f}"]
        if score is not None:
            scores = [score(x) for x in r["returns"]]
            cells += [f"{np.mean(scores):.6f}", f"{np.std(scores):.6f}"]
        writer.writerow(cells + [f"{x:.6f}" for x in r["returns"]])
    save_atomically(buffer.getvalue().encode(), path)


def eval_columns(path: str | Path) -> list[str]:
    """The column names of an eval.csv, in file order."""
    with open(path, newline="") as f:
        return next(csv.reader(f))


def read_eval_table(path: str | Path) -> dict[str, np.ndarray]:
    """Every column of an eval.csv by name: ``step`` as int64, the others as float64 (NaN where a row has fewer
    episodes than the widest)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    columns = eval_columns(path)
    table = {name: np.array([float(r[name]) if r.get(name) not in (None, "") else np.nan for r in rows])
             for name in columns}
    table[STEP] = table[STEP].astype(np.int64)
    return table


def read_eval_csv(path: str | Path, column: str = RETURN) -> tuple[np.ndarray, np.ndarray]:
    """(evaluation steps, ``column`` at each) of an eval.csv; ``column`` is the mean return by default."""
    table = read_eval_table(path)
    return table[STEP], table[column]


def episode_returns(table: dict[str, np.ndarray]) -> np.ndarray:
    """(evaluations, episodes): the ``return_i`` columns of ``read_eval_table``'s table, in episode order."""
    n = sum(1 for name in table if name.startswith("return_"))
    return np.stack([table[EPISODE_RETURN.format(i)] for i in range(n)], axis=1)
