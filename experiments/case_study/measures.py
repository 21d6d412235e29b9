"""What the hypothesis of one finished case-study run carries, measured from its model at the end of training, as
hypothesis_measures.json beside the run's eval.csv:

- over a grid of 121 states x 13 actions spanning MultiNormEnv's range (s in [0, 600], a in [-6, 6], r the reward of
  s + a), as M reads them (raw or scaled, the run's --hypothesis-input-scale): the share of M's first-layer units
  saturated and the spread of its unit embeddings;
- the localized h of a replay batch of B = --batch-size tuples drawn from the run's last checkpoint (the
  replay_step it was written at; the case study's measured grids checkpoint at the last step);
- h' along 10 fresh evaluation episodes of the final actor (seeds seed + 300000, ...), the episodes of the run's own
  evaluation protocol, and h_0 against the mean localized h.

    python -m experiments.case_study.measures experiments/results/case_study_measures/alh-g__non-bias__seed1

A model whose embeddings are the same for every tuple gives the same localized h to every sample and an h' that
never moves: its hypothesis is a constant, whatever the agent does with it. These measures tell such a model from
one whose hypotheses carry the tuples they were built from. The run's model file is opened through its script's
public door (experiments.shared.runs.open_model), its evaluation env built from the plug-in and the file's inputs.

Example:
    >>> from alh_wrappers import HypothesisModel
    >>> model = HypothesisModel(obs_dim=1, action_dim=1, hidden_dim=8)
    >>> sorted(embedding_measures(model, torch.rand(32, 3)))
    ['embedding_max_distance', 'embedding_mean_norm', 'saturated_share', 'saturated_units']
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np
import torch

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from cleanrl_alh.plumbing.checkpoints import load_checkpoint
from cleanrl_alh.plumbing.evaluation import evaluate_actor
from cleanrl_alh.plumbing.hypotheses import mini_batch_size
from envs import multinorm_reward
from experiments.shared.runner import run_dir_inside
from experiments.shared.runs import open_model

MEASURES = "hypothesis_measures.json"
GRID_STATES = np.linspace(0.0, 600.0, 121)
GRID_ACTIONS = np.linspace(-6.0, 6.0, 13)
EPISODES = 10


SATURATION = 5.0  # |z| above which a sigmoid's slope is below 0.0067, 1/37 of its slope at 0


def spread(vectors: torch.Tensor) -> dict[str, float]:
    """Of N vectors (N, d): the norm of their mean, the root mean square distance to that mean, and the largest
    distance between two of them (0, 0 for N identical vectors)."""
    vectors = vectors.detach().double()
    mean = vectors.mean(dim=0)
    return {"mean_norm": float(torch.linalg.vector_norm(mean)),
            "rms_to_mean": float(torch.linalg.vector_norm(vectors - mean, dim=1).pow(2).mean().sqrt()),
            "max_distance": float(torch.cdist(vectors, vectors).max())}


@torch.no_grad()
def embedding_measures(model: HypothesisModel, x: torch.Tensor) -> dict[str, float]:
    """Of M on the tuples ``x`` (N, input_dim), as M reads them (the states on M's input scale):

    - saturated_share: the share of (first-layer unit, tuple) pairs whose pre-activation |z| exceeds SATURATION;
    - saturated_units: the share of first-layer units saturated on every tuple of ``x``;
    - embedding_mean_norm: the norm of the mean unit embedding (1 when every tuple has the same embedding);
    - embedding_max_distance: the largest distance between two tuples' unit embeddings (0 then; at most 2)."""
    x = torch.as_tensor(x, dtype=torch.float32)
    saturated = model.encoder[0](x).abs() > SATURATION
    e = spread(model.encode(x))
    return {"saturated_share": float(saturated.double().mean()),
            "saturated_units": float(saturated.all(dim=0).double().mean()),
            "embedding_mean_norm": e["mean_norm"], "embedding_max_distance": e["max_distance"]}


def angle_degrees(u: torch.Tensor, v: torch.Tensor) -> float:
    """The angle between two vectors, in degrees (nan when either is 0)."""
    u, v = u.detach().double().reshape(-1), v.detach().double().reshape(-1)
    norms = float(torch.linalg.vector_norm(u) * torch.linalg.vector_norm(v))
    if norms == 0:
        return math.nan
    return math.degrees(math.acos(max(-1.0, min(1.0, float(u @ v) / norms))))


@torch.no_grad()
def hypothesis_measures(model: HypothesisModel, grid: torch.Tensor, batch: torch.Tensor, mini_batch_size: int,
                        episodes_h: list[torch.Tensor], generator: torch.Generator | None = None) -> dict[str, float]:
    """Every measure of one model, as M reads its tuples:

    - ``embedding_measures`` over ``grid`` (tuples spanning the state and action range);
    - localized_*: the ``spread`` of the localized h of a replay ``batch`` of tuples (B, input_dim), multisets of
      ``mini_batch_size`` drawn with ``generator``;
    - adaptive_*: the ``spread`` of h' along each evaluation episode of ``episodes_h`` (one (T, d_H) tensor an
      episode, the h' each action was chosen with, the first being h_0), averaged over the episodes;
      adaptive_later_*: the same without the first (how far h' moves once it has left h_0); adaptive_all_*: over
      all their steps;
    - h0_norm, and h0_angle_to_localized: the angle (degrees) between h_0, where rollout and evaluation start,
      and the mean localized h, what training feeds."""
    s, a, r = torch.as_tensor(batch, dtype=torch.float32).split([model.obs_dim, model.action_dim, 1], dim=1)
    indices = model.localization_indices(len(batch), mini_batch_size, generator)
    localized = model.localized(s, a, r, mini_batch_size, indices)
    out = embedding_measures(model, grid)
    out.update({f"localized_{k}": v for k, v in spread(localized).items()})
    per_episode = [spread(h) for h in episodes_h]
    out.update({f"adaptive_{k}": sum(s[k] for s in per_episode) / len(per_episode) for k in per_episode[0]})
    later = [spread(h[1:]) for h in episodes_h if len(h) > 1]
    out.update({f"adaptive_later_{k}": sum(s[k] for s in later) / len(later) for k in later[0]} if later else {})
    out.update({f"adaptive_all_{k}": v for k, v in spread(torch.cat(episodes_h)).items()})
    out["h0_norm"] = float(torch.linalg.vector_norm(model.h0.double()))
    out["h0_angle_to_localized"] = angle_degrees(model.h0, localized.mean(dim=0))
    return out


def grid_tuples() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, a, r) of every state of GRID_STATES with every action of GRID_ACTIONS, raw: (N, 1), (N, 1), (N, 1)."""
    s, a = (x.reshape(-1, 1) for x in np.meshgrid(GRID_STATES, GRID_ACTIONS, indexing="ij"))
    return s, a, multinorm_reward(s + a)


def measure(run: Path, file) -> dict:
    """The measures of the run folder ``run`` (the one a script wrote: its model file, opened as ``file``, and
    checkpoint.pt)."""
    args, model, inputs = file.args, file.model, file.inputs

    def m_states(s_networks: torch.Tensor) -> torch.Tensor:  # the networks' states -> the states M reads
        return s_networks if inputs.hypothesis is None else inputs.hypothesis(s_networks)

    s, a, r = grid_tuples()
    s_net = torch.as_tensor(s if inputs.obs is None else inputs.obs(s), dtype=torch.float32)
    grid = torch.cat([m_states(s_net), torch.as_tensor(a, dtype=torch.float32),
                      torch.as_tensor(r, dtype=torch.float32)], dim=1)

    checkpoint = load_checkpoint(str(run / "checkpoint.pt"), file.script, trusted=True)
    data = checkpoint["replay_buffer"]["data"]
    generator = torch.Generator().manual_seed(args.seed)
    rows = torch.randint(len(data["obs"]), (args.batch_size,), generator=generator)
    batch = torch.cat([m_states(data["obs"][rows]), data["actions"][rows], data["rewards"][rows]], dim=1)

    episodes_h = []
    for k in range(EPISODES):
        seen = []

        def act(s, h, seen=seen):
            seen.append(h[0].clone())
            return file.actor(s, h)

        seed = args.seed + 300_000 + k
        env = HypothesisObservationWrapper(inputs.make(args.env_id), model, args.adaptation, not args.authors_rollout,
                                           inputs.hypothesis)
        evaluate_actor(env, file.actor, "cpu", 1, seed, inputs, act=act)
        episodes_h.append(torch.stack(seen))
    b_mini = mini_batch_size(args.batch_size, args.mini_batch_size)
    out = hypothesis_measures(model, grid, batch, b_mini, episodes_h, generator)
    return {"replay_step": checkpoint["step"], "model_step": args.total_timesteps, **out}


def record_measures(folder: Path, file=None) -> None:
    """After a case-study run with a hypothesis model and a checkpoint (the replay batch comes from it): MEASURES in
    its results folder (written atomically). Runs without either have none. ``file``: the run's model file, if it
    was opened already (experiments.shared.runs.open_model)."""
    run = run_dir_inside(folder)
    if not (run / "checkpoint.pt").is_file():
        return
    if file is None:
        (model_file,) = run.glob("*.cleanrl_model")
        file = open_model(model_file)
    if not file.args.hypothesis:
        return
    with torch.no_grad():
        measures = measure(run, file)
    tmp = folder / (MEASURES + ".tmp")
    tmp.write_text(json.dumps(measures, indent=1, sort_keys=True))
    os.replace(tmp, folder / MEASURES)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.case_study.measures", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", type=Path, nargs="+", help="case-study results folders of single runs")
    for folder in parser.parse_args(argv).folders:
        record_measures(folder)
        print(folder / MEASURES)


if __name__ == "__main__":
    main()
