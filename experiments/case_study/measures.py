"""What the hypothesis of one finished case-study run carries (alh_wrappers.diagnostics), measured from its model at
the end of training, as hypothesis_measures.json beside the run's eval.csv:

- over a grid of 121 states x 13 actions spanning MultiNormEnv's range (s in [0, 600], a in [-6, 6], r the reward of
  s + a), as M reads them (raw or scaled, the run's --hypothesis-input-scale): the share of M's first-layer units
  saturated and the spread of its unit embeddings;
- the localized h of a replay batch of B = --batch-size tuples drawn from the run's last checkpoint (the
  replay_step it was written at; the case study's measured grids checkpoint at the last step);
- h' along 10 fresh evaluation episodes of the final actor (seeds seed + 300000, ...), the episodes of the run's own
  evaluation protocol, and h_0 against the mean localized h.

    python -m experiments.case_study.measures experiments/results/case_study_measures/alh-g__non-bias__seed1
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from alh_wrappers import HypothesisModel
from alh_wrappers.diagnostics import hypothesis_measures
from cleanrl_alh.plumbing.checkpoints import load_checkpoint, saved_args
from cleanrl_alh.plumbing.checks import mini_batch_size
from cleanrl_alh.plumbing.env_ids import bias_scheme_eval_options
from cleanrl_alh.plumbing.evaluation import evaluate_actor
from cleanrl_alh.plumbing.obs_maps import hypothesis_input, obs_scaling
from envs import multinorm_reward
from experiments.shared.runner import run_dir_inside

MEASURES = "hypothesis_measures.json"
GRID_STATES = np.linspace(0.0, 600.0, 121)
GRID_ACTIONS = np.linspace(-6.0, 6.0, 13)
EPISODES = 10


def grid_tuples() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, a, r) of every state of GRID_STATES with every action of GRID_ACTIONS, raw: (N, 1), (N, 1), (N, 1)."""
    s, a = (x.reshape(-1, 1) for x in np.meshgrid(GRID_STATES, GRID_ACTIONS, indexing="ij"))
    return s, a, multinorm_reward(s + a)


def measure(run: Path, saved: dict) -> dict:
    """The measures of the run folder ``run`` (the one a script wrote: its model file, loaded as ``saved``, and
    checkpoint.pt)."""
    script = importlib.import_module(f"cleanrl_alh.{saved['script']}")
    args = saved_args(script.Args, saved)
    space = gym.make(args.env_id).observation_space
    scaling = obs_scaling(space, args.scale_bounded_obs)
    to_m = hypothesis_input(space, args.scale_bounded_obs, args.hypothesis_input_scale)

    def m_states(s_networks: torch.Tensor) -> torch.Tensor:  # the networks' states -> the states M reads
        return s_networks if to_m is None else to_m(s_networks)

    model = HypothesisModel(1, 1, hypothesis_dim=args.hypothesis_dim, hidden_dim=args.hypothesis_hidden_dim)
    model.load_state_dict(saved["hypothesis_model"])
    s, a, r = grid_tuples()
    s_net = torch.as_tensor(s if scaling is None else scaling(s), dtype=torch.float32)
    grid = torch.cat([m_states(s_net), torch.as_tensor(a, dtype=torch.float32),
                      torch.as_tensor(r, dtype=torch.float32)], dim=1)

    checkpoint = load_checkpoint(str(run / "checkpoint.pt"), saved["script"], trusted=True)
    data = checkpoint["replay_buffer"]["data"]
    generator = torch.Generator().manual_seed(args.seed)
    rows = torch.randint(len(data["obs"]), (args.batch_size,), generator=generator)
    batch = torch.cat([m_states(data["obs"][rows]), data["actions"][rows], data["rewards"][rows]], dim=1)

    actor = script.build_agent(args, 1, gym.make(args.env_id).action_space, "cpu")[0]
    actor.load_state_dict(saved["actor"])
    episodes_h = []
    for k in range(EPISODES):
        seen = []

        def act(s, h, seen=seen):
            seen.append(h[0].clone())
            return actor(s, h)

        seed = args.seed + 300_000 + k
        env = script.make_env(args.env_id, seed, 0, False, "", model, adaptive=args.adaptation,
                              reset_hypothesis=not args.authors_rollout, scaling=scaling, hypothesis_input=to_m)()
        evaluate_actor(env, actor, "cpu", 1, seed, bias_scheme_eval_options(args.bias_scheme), scaling=scaling, act=act)
        episodes_h.append(torch.stack(seen))
    b_mini = mini_batch_size(args.batch_size, args.mini_batch_size)
    out = hypothesis_measures(model, grid, batch, b_mini, episodes_h, generator)
    return {"replay_step": checkpoint["step"], "model_step": args.total_timesteps, **out}


def record_measures(folder: Path) -> None:
    """After a case-study run with a hypothesis model and a checkpoint (the replay batch comes from it): MEASURES in
    its results folder (written atomically). Runs without either have none."""
    run = run_dir_inside(folder)
    if not (run / "checkpoint.pt").is_file():
        return
    (model_file,) = run.glob("*.cleanrl_model")
    saved = torch.load(model_file, map_location="cpu", weights_only=True)
    if not saved["args"]["hypothesis"]:
        return
    with torch.no_grad():
        measures = measure(run, saved)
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
