"""Case study on MultiNormEnv (paper Sec. 2 and 4.2, Figures 3 to 7): TD3, ALH-g and ALH-a under
the non-bias and the bias scheme, each run one process of td3_alh.py; on request the same grid on SAC
(agents sac, sac-alh-g, sac-alh-a: sac_alh.py with --no-hypothesis, the default, --adaptive), and each
agent at the input scale its script does not default to: td3-scaled, alh-g-scaled and alh-a-scaled run
td3_alh.py with --scale-bounded-obs (s mapped onto [-1, 1]), sac-raw, sac-alh-g-raw and sac-alh-a-raw run
sac_alh.py with --no-scale-bounded-obs (raw s); alh-g-scaled-m-raw, alh-a-scaled-m-raw and alh-a-m-scaled are
alh-g-scaled, alh-a-scaled and alh-a with the hypothesis model on the other states than the networks
(--hypothesis-input-scale); alh-g-no-localization-no-adaptation[-scaled] and alh-a-no-adaptation[-scaled] are
controls with those ablation flags; td3-zero-h and td3-constant-h (and their -scaled) are plain TD3 given ALH's
input width (--stand-in-hypothesis zero or constant), td3-start-only and td3-bias-step (and their -scaled) plain TD3
started as td3-constant-h, its first biases learning at the usual rate or at 1 + sum |h_i| times it
(--stand-in-hypothesis start-only or bias-step). The agent's name is in its run folder and done.json, its
flags in its argv.

    python -m experiments.case_study.run                  # the default budget: 5 seeds, 50k steps
    python -m experiments.case_study.run --seeds 10 --total-timesteps 100000 --results DIR
    python -m experiments.case_study.run --paper          # the paper's budget: 2M steps, 10 seeds
    python -m experiments.case_study.run --agents sac sac-alh-g sac-alh-a --schemes non-bias --seeds 10 --results DIR
    python -m experiments.case_study.run --agents td3-scaled alh-g-scaled alh-a-scaled --seeds 30 --results DIR
    python -m experiments.case_study.run --agents td3-scaled --first-seed 31 --seeds 60 --results DIR  # seeds 31-90
    python -m experiments.case_study.plot             # figures and tables from the results

The authors' case-study configuration (docs/design.md#case-study-configuration, their run_experiments_toy.sh
and main_toy.py): actor, critics, M and phi all 64 wide, truncation at the 100-step limit stored as terminal,
B = 512, B_mini = 128, 25k random warm-up steps, evaluation every 5000 steps over 10 episodes from
U(0, 600). --cleanrl-width runs the same grid with CleanRL's 256-wide actor and critics and
bootstrapping through truncation instead, for comparison. One torch thread per process (the fast
layout for these small networks on a CPU). Runs go seed by seed (every agent and scheme of seed 1,
then of seed 2, ...), so an interrupted grid has balanced seeds. Each run keeps, in its folder
under --results: eval.csv, eval_states.npz (the states of every evaluation episode, in raw s),
value_curve.npz (the critic's value curve at the end of training), value_curves.npz (at every evaluation),
for an agent with hypotheses hypothesis_measures.json (what its hypothesis carries, experiments/case_study/measures.py)
and done.json (its command and wall time; for a run that stopped on a non-finite loss, where). A repeated
command skips finished runs and resumes unfinished ones from their last checkpoint.
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

import numpy as np
import torch

from cleanrl_alh.plumbing.eval_csv import EVAL_CSV
from cleanrl_alh.plumbing.evaluation import value_reader
from cleanrl_alh.plumbing.files import STOPPED
from envs import VALUE_GRID, value_curve
from experiments.case_study.measures import record_measures
from experiments.shared.outputs import check_output_folder
from experiments.shared.runner import ROOT, is_done, run_all, run_dir_inside
from experiments.shared.runs import open_model


def base_agent(agent: str) -> str:
    """The plain learner an agent builds on: TD3, or SAC for the SAC agents."""
    return "sac" if agent.startswith("sac") else "td3"


BASE_AGENTS = {"td3": ["--no-hypothesis"], "alh-g": [], "alh-a": ["--adaptive"],
               # controls: ALH-g whose actor and critics never get a hypothesis about the state at hand (one M(o) of
               # the whole batch in training, the live h_0 in rollout and a fixed h_0 in evaluation), and ALH-a
               # evaluated with h_0 fixed
               "alh-g-no-localization-no-adaptation": ["--no-localization", "--no-adaptation"],
               "alh-a-no-adaptation": ["--adaptive", "--no-adaptation"],
               # plain TD3 given ALH's input width: the d_H extra inputs get h = 0, or one fixed random unit vector
               "td3-zero-h": ["--no-hypothesis", "--stand-in-hypothesis", "zero"],
               "td3-constant-h": ["--no-hypothesis", "--stand-in-hypothesis", "constant"],
               # plain TD3 of plain width started as td3-constant-h (W_h h folded into the first biases), and the same
               # with those biases learning 1 + sum |h_i| times as fast: the constant input taken apart
               "td3-start-only": ["--no-hypothesis", "--stand-in-hypothesis", "start-only"],
               "td3-bias-step": ["--no-hypothesis", "--stand-in-hypothesis", "bias-step"],
               "sac": ["--no-hypothesis"], "sac-alh-g": [], "sac-alh-a": ["--adaptive"]}
# The input scale each agent's script does not default to, as an agent of its own whose folder, done.json and
# argv say so: td3_alh.py feeds raw states by default (the authors'), sac_alh.py scaled ones (docs/design.md).
DEFAULT_SCALE = {"td3": "raw", "sac": "scaled"}
OTHER_SCALE = {"td3": ("scaled", "--scale-bounded-obs"), "sac": ("raw", "--no-scale-bounded-obs")}
# in report order: each learner's agents at its script's input scale, then at the other
AGENTS = {f"{agent}-{OTHER_SCALE[base][0]}" if other else agent: [*flags, OTHER_SCALE[base][1]] if other else flags
          for base in OTHER_SCALE for other in (False, True)
          for agent, flags in BASE_AGENTS.items() if base_agent(agent) == base}
# The hypothesis model's input as a choice of its own (--hypothesis-input-scale): each agent is the one named first,
# with M reading the other states than its networks do ("-m-raw": M on raw states, "-m-scaled": on scaled ones).
M_INPUT_AGENTS = {"alh-g-scaled-m-raw": ("alh-g-scaled", "raw"), "alh-a-scaled-m-raw": ("alh-a-scaled", "raw"),
                  "alh-a-m-scaled": ("alh-a", "scaled")}
_td3_agents = [a for a in AGENTS if base_agent(a) == "td3"]
AGENTS = {**{a: AGENTS[a] for a in _td3_agents},
          **{name: [*AGENTS[of], "--hypothesis-input-scale", m] for name, (of, m) in M_INPUT_AGENTS.items()},
          **{a: flags for a, flags in AGENTS.items() if a not in _td3_agents}}


def input_scale(agent: str) -> str:
    """'raw' or 'scaled': the states an agent's networks saw (and its hypothesis model, but for M_INPUT_AGENTS)."""
    if agent in M_INPUT_AGENTS:
        return input_scale(M_INPUT_AGENTS[agent][0])
    base = base_agent(agent)
    other = OTHER_SCALE[base][0]
    return other if agent.endswith(f"-{other}") else DEFAULT_SCALE[base]


def hypothesis_input_scale(agent: str) -> str:
    """'raw' or 'scaled': the states an agent's hypothesis model read."""
    return M_INPUT_AGENTS[agent][1] if agent in M_INPUT_AGENTS else input_scale(agent)


def plain_agent(agent: str) -> str:
    """The plain learner at the agent's own input scale: what a hypothesis is compared with."""
    base = base_agent(agent)
    return f"{base}-{OTHER_SCALE[base][0]}" if input_scale(agent) == OTHER_SCALE[base][0] else base


def at_other_scale(agent: str) -> str:
    """The same agent at the other input scale (td3 <-> td3-scaled, sac-raw <-> sac)."""
    other = OTHER_SCALE[base_agent(agent)][0]
    return agent[: -len(other) - 1] if agent.endswith(f"-{other}") else f"{agent}-{other}"


AGENT_SCRIPTS = {agent: "sac_alh" if agent.startswith("sac") else "td3_alh" for agent in AGENTS}
DEFAULT_AGENTS = ["td3", "alh-g", "alh-a"]  # the paper's grid
SCHEMES = {"non-bias": [], "bias": ["--bias-scheme"]}
CASE_STUDY_FLAGS = ["--env-id", "MultiNormEnv-v0", "--batch-size", "512", "--mini-batch-size", "128",
                    "--hypothesis-hidden-dim", "64", "--eval-episodes", "10", "--save-eval-states",
                    "--save-value-curves", "--save-model", "--torch-threads", "1", "--no-progress"]
AUTHORS_CONFIG = ["--hidden-dim", "64", "--truncation-as-terminal"]
CLEANRL_WIDTH = ["--hidden-dim", "256"]
DEFAULT_RESULTS = ROOT / "experiments" / "results" / "case_study"


def record_value_curve(folder: Path):
    """After a run: the critic's value curve over VALUE_GRID at the end of training, with the h' left at
    the end of the last evaluation episode for an ALH critic (as the authors did; a control's fixed h for a
    stand-in), as value_curve.npz; the run's eval.csv, eval_states.npz and (runs with --save-value-curves)
    value_curves.npz beside it. The critics are those of the script that made the run, opened through its public
    door (experiments.shared.runs.open_model); returns the opened model file. A run that stopped on a non-finite
    loss saved no model: its files up to there and stopped.json are what it leaves (returns None)."""
    run = run_dir_inside(folder)
    for name in (EVAL_CSV, "eval_states.npz", "value_curves.npz", STOPPED):
        if (run / name).is_file():
            shutil.copy(run / name, folder / name)
    if (run / STOPPED).is_file():  # stopped on a non-finite loss: no model file, its value curves are what it has
        return None
    (model_file,) = run.glob("*.cleanrl_model")
    # the file's own critics at the h' its last evaluation left (None without hypotheses), reading the raw grid
    # mapped as their states were (--scale-bounded-obs)
    file = open_model(model_file)
    raw, normalised = value_curve(value_reader(file.critics, file.last_eval_h, "cpu", file.inputs.obs), VALUE_GRID)
    np.savez(folder / "value_curve.npz", grid=VALUE_GRID, raw=raw, normalised=normalised)
    return file


def record_run(folder: Path) -> None:
    """After a run: its value curve (record_value_curve) and, for a run with a hypothesis model, what its
    hypothesis carries (measures.record_measures), from its model file opened once."""
    file = record_value_curve(folder)
    if file is not None:
        record_measures(folder, file)


def reuse_finished(todo, sources: list[Path]) -> int:
    """Copy into the grid every run that a folder of ``sources`` finished with the same config (output
    files and all, without its runs/ folder of checkpoints), instead of running it again. Returns how many."""
    copied = 0
    for folder, _, config in todo:
        for source in sources:
            if not is_done(folder, config) and is_done(source / folder.name, config):
                if folder.exists():
                    shutil.rmtree(folder)
                shutil.copytree(source / folder.name, folder, ignore=shutil.ignore_patterns("runs", "log.txt"))
                copied += 1
    return copied


def jobs(agents, schemes, seeds, total_timesteps, learning_starts, eval_frequency, results: Path,
         cleanrl_width=False, checkpoint_frequency=20_000):
    out = []
    config_flags = CLEANRL_WIDTH if cleanrl_width else AUTHORS_CONFIG
    for seed in seeds:
        for scheme in schemes:
            for agent in agents:
                script = ROOT / "cleanrl_alh" / f"{AGENT_SCRIPTS[agent]}.py"
                argv = [str(script), *CASE_STUDY_FLAGS, *config_flags, *AGENTS[agent], *SCHEMES[scheme],
                        "--seed", str(seed), "--total-timesteps", str(total_timesteps),
                        "--learning-starts", str(learning_starts), "--eval-frequency", str(eval_frequency),
                        "--checkpoint-frequency", str(checkpoint_frequency), "--exp-name", f"{agent}__{scheme}"]
                config = {"agent": agent, "scheme": scheme, "seed": seed, "argv": argv[1:]}
                out.append((results / f"{agent}__{scheme}__seed{seed}", argv, config))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.case_study.run", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--paper", action="store_true",
                        help="the paper's budget: 2M steps, 10 seeds, 25k warm-up, evaluation every 5000 steps")
    parser.add_argument("--seeds", type=int, default=5, help="number of seeds (1, 2, ... unless --first-seed)")
    parser.add_argument("--first-seed", type=int, default=1, help="the first seed: fresh seeds for a planned test")
    parser.add_argument("--total-timesteps", type=int, default=50_000)
    parser.add_argument("--learning-starts", type=int, default=25_000)
    parser.add_argument("--eval-frequency", type=int, default=5000)
    parser.add_argument("--checkpoint-frequency", type=int, default=20_000,
                        help="steps between the checkpoints an interrupted run resumes from")
    parser.add_argument("--cleanrl-width", action="store_true",
                        help="256-wide actor and critics, bootstrapping through truncation (not the authors' setting)")
    parser.add_argument("--agents", nargs="+", default=DEFAULT_AGENTS, choices=list(AGENTS),
                        help="default: TD3, ALH-g and ALH-a (td3_alh.py); sac, sac-alh-g and sac-alh-a run sac_alh.py")
    parser.add_argument("--schemes", nargs="+", default=list(SCHEMES), choices=list(SCHEMES))
    parser.add_argument("--jobs", type=int, default=os.cpu_count(), help="runs in parallel (default: cores)")
    parser.add_argument("--results", type=Path, default=DEFAULT_RESULTS)
    parser.add_argument("--reuse-from", type=Path, nargs="+", default=[],
                        help="results folders whose finished runs of the same config are copied rather than rerun")
    opts = parser.parse_args(argv)
    if opts.paper:
        opts.seeds, opts.total_timesteps, opts.learning_starts, opts.eval_frequency = 10, 2_000_000, 25_000, 5000
    for name in ("seeds", "first_seed", "total_timesteps", "eval_frequency", "jobs", "checkpoint_frequency"):
        if getattr(opts, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    if opts.learning_starts < 512:
        parser.error("--learning-starts must be at least the batch size, 512")
    check_output_folder(opts.results)
    torch.set_num_threads(1)
    seeds = range(opts.first_seed, opts.first_seed + opts.seeds)
    todo = jobs(opts.agents, opts.schemes, seeds, opts.total_timesteps, opts.learning_starts,
                opts.eval_frequency, opts.results, opts.cleanrl_width, opts.checkpoint_frequency)
    if opts.reuse_from:
        print(f"{reuse_finished(todo, opts.reuse_from)} finished runs copied from "
              + ", ".join(map(str, opts.reuse_from)), flush=True)
    failed = run_all(todo, opts.jobs, finish=record_run)
    if failed:
        raise SystemExit(f"case_study.py: error: {len(failed)} runs failed: " + ", ".join(f.name for f in failed))
    print(f"results in {opts.results}; plot them with: python -m experiments.case_study.plot --results {opts.results}")


if __name__ == "__main__":
    main()
