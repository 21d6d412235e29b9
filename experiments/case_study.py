"""Case study on MultiNormEnv (paper Sec. 2 and 4.2, Figures 3 to 7): TD3, ALH-g and ALH-a under
the non-bias and the bias scheme, each run one process of td3_alh.py.

    python experiments/case_study.py                  # the default budget (under 40 min on 2 cores)
    python experiments/case_study.py --paper          # the paper's budget: 2M steps, 10 seeds
    python experiments/plot_case_study.py             # figures and table from the results

Case-study settings (SPEC.md): M and phi 64 wide, B = 512, B_mini = 128, evaluation every
--eval-frequency steps over 10 episodes from U(0, 600), one torch thread per process (the fast
layout for these small networks on a CPU). Each run keeps, in its folder under --results:
eval.csv, eval_states.npz (the states of every evaluation episode) and value_curve.npz (the
critic's value curve at the end of training). A repeated command skips finished runs.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments.common import ROOT, load_script, run_all, run_dir_inside  # noqa: E402

AGENTS = {"td3": ["--no-hypothesis"], "alh-g": [], "alh-a": ["--adaptive"]}
SCHEMES = {"non-bias": [], "bias": ["--bias-scheme"]}
CASE_STUDY_FLAGS = ["--env-id", "MultiNormEnv-v0", "--batch-size", "512", "--mini-batch-size", "128",
                    "--hypothesis-hidden-dim", "64", "--eval-episodes", "10", "--save-eval-states",
                    "--save-model", "--torch-threads", "1", "--no-progress"]
DEFAULT_RESULTS = ROOT / "experiments" / "results" / "case_study"
STATE_GRID = np.linspace(0.0, 600.0, 601)


def critic_value_curve(qf1, qf2, grid, h=None):
    """SPEC.md's value monitoring: for each s' of ``grid``, the mean of min(Q1, Q2)(s' - 1, +1) and
    min(Q1, Q2)(s' + 1, -1) (both steps land on s'), then min-max normalised to [0, 1].

    ``h`` is the hypothesis given to an ALH critic for every point (None for plain TD3).
    Returns (raw values, normalised values)."""
    s = torch.as_tensor(np.asarray(grid), dtype=torch.float32).reshape(-1, 1)
    ones = torch.ones_like(s)
    hs = None if h is None else torch.as_tensor(h, dtype=torch.float32).reshape(1, -1).expand(len(s), -1)
    with torch.no_grad():
        left = torch.min(qf1(s - 1, ones, hs), qf2(s - 1, ones, hs))
        right = torch.min(qf1(s + 1, -ones, hs), qf2(s + 1, -ones, hs))
    values = ((left + right) / 2).reshape(-1).numpy().astype(np.float64)
    span = values.max() - values.min()
    return values, (values - values.min()) / span if span > 0 else np.zeros_like(values)


def record_value_curve(folder: Path) -> None:
    """After a run: the critic's value curve over STATE_GRID, with the h' left at the end of the
    last evaluation episode for an ALH critic (as the authors did); kept as value_curve.npz."""
    td3 = load_script("td3_alh")
    run = run_dir_inside(folder)
    (model_file,) = run.glob("*.cleanrl_model")
    saved = torch.load(model_file, map_location="cpu", weights_only=False)
    h_dim = saved["args"]["hypothesis_dim"] if saved["args"]["hypothesis"] else 0
    qf1, qf2 = td3.QNetwork(1, 1, h_dim), td3.QNetwork(1, 1, h_dim)
    qf1.load_state_dict(saved["qf1"])
    qf2.load_state_dict(saved["qf2"])
    h = saved["last_eval_h"] if h_dim else None
    raw, normalised = critic_value_curve(qf1, qf2, STATE_GRID, h)
    np.savez(folder / "value_curve.npz", grid=STATE_GRID, raw=raw, normalised=normalised)
    for name in ("eval.csv", "eval_states.npz"):
        shutil.copy(run / name, folder / name)


def jobs(agents, schemes, seeds, total_timesteps, learning_starts, eval_frequency, results: Path):
    out = []
    for scheme in schemes:
        for agent in agents:
            for seed in seeds:
                argv = [str(ROOT / "cleanrl_alh" / "td3_alh.py"), *CASE_STUDY_FLAGS, *AGENTS[agent],
                        *SCHEMES[scheme], "--seed", str(seed), "--total-timesteps", str(total_timesteps),
                        "--learning-starts", str(learning_starts), "--eval-frequency", str(eval_frequency),
                        "--exp-name", f"{agent}__{scheme}"]
                config = {"agent": agent, "scheme": scheme, "seed": seed, "argv": argv[1:]}
                out.append((results / f"{agent}__{scheme}__seed{seed}", argv, config))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--paper", action="store_true",
                        help="the paper's budget: 2M steps, 10 seeds, 25k warm-up, evaluation every 5000 steps")
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds (1, 2, ...)")
    parser.add_argument("--total-timesteps", type=int, default=15000)
    parser.add_argument("--learning-starts", type=int, default=2000)
    parser.add_argument("--eval-frequency", type=int, default=1000)
    parser.add_argument("--agents", nargs="+", default=list(AGENTS), choices=list(AGENTS))
    parser.add_argument("--schemes", nargs="+", default=list(SCHEMES), choices=list(SCHEMES))
    parser.add_argument("--jobs", type=int, default=os.cpu_count(), help="runs in parallel (default: cores)")
    parser.add_argument("--results", type=Path, default=DEFAULT_RESULTS)
    opts = parser.parse_args(argv)
    if opts.paper:
        opts.seeds, opts.total_timesteps, opts.learning_starts, opts.eval_frequency = 10, 2_000_000, 25_000, 5000
    for name in ("seeds", "total_timesteps", "eval_frequency", "jobs"):
        if getattr(opts, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    if opts.learning_starts < 512:
        parser.error("--learning-starts must be at least the batch size, 512")
    torch.set_num_threads(1)
    todo = jobs(opts.agents, opts.schemes, range(1, opts.seeds + 1), opts.total_timesteps, opts.learning_starts,
                opts.eval_frequency, opts.results)
    failed = run_all(todo, opts.jobs, finish=record_value_curve)
    if failed:
        raise SystemExit(f"case_study.py: error: {len(failed)} runs failed: " + ", ".join(f.name for f in failed))
    print(f"results in {opts.results}; plot them with: python experiments/plot_case_study.py --results {opts.results}")


if __name__ == "__main__":
    main()
