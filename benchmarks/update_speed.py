"""Updates per second of td3_alh.py and ddpg_alh.py after warm-up, against this machine's GEMM bound.

    python benchmarks/update_speed.py                  # Hopper-v4, 1000 timed updates per variant
    python benchmarks/update_speed.py --updates 300 --variants td3-plain td3-alh-a

Each variant runs the real script in this process (default flags, so 256-wide networks and
B = 256), twice: once for the warm-up steps only and once for warm-up plus N updates; the
difference of the two wall times is the time of N training steps (env step, action, update,
logging). The GEMM bound is measured in the same run: every matrix multiply that one training
step issues is recorded (shape and count) and timed alone with torch.mm; their sum is the time
a step would take if it did nothing but its matrix multiplies at this CPU's rate.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments.common import load_script  # noqa: E402

VARIANTS = {
    "td3-plain": ("td3_alh", {"hypothesis": False}),
    "td3-alh-g": ("td3_alh", {}),
    "td3-alh-a": ("td3_alh", {"adaptive": True}),
    "ddpg-plain": ("ddpg_alh", {"hypothesis": False}),
    "ddpg-alh-a": ("ddpg_alh", {"adaptive": True}),
}
BASELINE = {"td3_alh": "td3-plain", "ddpg_alh": "ddpg-plain"}


class MatmulRecorder(TorchDispatchMode):
    """Counts (m, k, n) of every mm / addmm / bmm that runs, forward and backward."""

    def __init__(self):
        super().__init__()
        self.shapes = collections.Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if name in ("mm", "addmm"):
            a, b = (args[0], args[1]) if name == "mm" else (args[1], args[2])
            self.shapes[(a.shape[0], a.shape[1], b.shape[1])] += 1
        elif name == "bmm":
            a, b = args[0], args[1]
            self.shapes[(a.shape[0] * a.shape[1], a.shape[2], b.shape[2])] += 1
        return func(*args, **(kwargs or {}))


def mm_seconds(m, k, n, repeats):
    a, b = torch.randn(m, k), torch.randn(k, n)
    for _ in range(10):
        a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return (time.perf_counter() - start) / repeats


def run(script, flags, env_id, warmup, steps, runs_dir):
    args = script.Args(env_id=env_id, total_timesteps=warmup + steps, learning_starts=warmup,
                       eval_frequency=10**9, progress=False, runs_dir=runs_dir, cuda=False, **flags)
    start = time.perf_counter()
    script.main(args)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="Hopper-v4")
    parser.add_argument("--updates", type=int, default=1000, help="timed training steps per variant")
    parser.add_argument("--warmup", type=int, default=1000, help="random steps before the first update")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    opts = parser.parse_args()
    if opts.threads:
        torch.set_num_threads(opts.threads)
    scripts = {name: load_script(name) for name in {VARIANTS[v][0] for v in opts.variants}}
    # one full cycle of the periodic work: policy_frequency = 2, delta_mem = 10
    cycle = 20
    results = {}
    with tempfile.TemporaryDirectory() as runs_dir:
        # one untimed run first: imports, MuJoCo model compilation and torch's first-call costs
        first_script, first_flags = VARIANTS[opts.variants[0]]
        run(scripts[first_script], first_flags, opts.env_id, opts.warmup, 50, runs_dir)
        for variant in opts.variants:
            script_name, flags = VARIANTS[variant]
            script = scripts[script_name]
            seconds = run(script, flags, opts.env_id, opts.warmup, opts.updates, runs_dir)
            seconds -= run(script, flags, opts.env_id, opts.warmup, 0, runs_dir)
            with MatmulRecorder() as with_steps:
                run(script, flags, opts.env_id, opts.warmup, cycle, runs_dir)
            with MatmulRecorder() as warmup_only:
                run(script, flags, opts.env_id, opts.warmup, 0, runs_dir)
            shapes = with_steps.shapes - warmup_only.shapes
            gemm = sum(count * mm_seconds(*shape, repeats=200) for shape, count in shapes.items()) / cycle
            flops = sum(count * 2 * m * k * n for (m, k, n), count in shapes.items()) / cycle
            results[variant] = (opts.updates / seconds, gemm, flops)
            print(f"{variant}: {opts.updates / seconds:.1f} updates/s", flush=True)

    print(f"\n{opts.env_id}, {torch.get_num_threads()} torch threads, {opts.updates} timed updates per variant\n")
    print("| variant | updates/s | vs plain of same script | MFLOP/update (GEMM) | GEMM-bound updates/s "
          "| fraction of GEMM bound |")
    print("|---|---|---|---|---|---|")
    for variant, (rate, gemm, flops) in results.items():
        base = results.get(BASELINE[VARIANTS[variant][0]])
        ratio = f"{rate / base[0]:.2f}x" if base else "-"
        print(f"| {variant} | {rate:.1f} | {ratio} | {flops / 1e6:.0f} | {1 / gemm:.1f} | {rate * gemm:.2f} |")


if __name__ == "__main__":
    main()
