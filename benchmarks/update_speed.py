"""Updates per second of the agent scripts after warm-up, every variant repeated and interleaved, against
this machine's GEMM bound, and where a training step's time goes, for two shapes side by side.

    python benchmarks/update_speed.py --threads 1      # both shapes, every variant, 5 repeats of 500 updates
    python benchmarks/update_speed.py --shapes case-study --variants td3-plain td3-alh-a --repeats 3
    python benchmarks/update_speed.py --compare /tmp/base   # also an older checkout, interleaved with this one
    python benchmarks/update_speed.py --device cuda --profile-updates 0

Shapes: 'hopper' is Hopper-v4 with the scripts' defaults (256-wide networks, B = 256); 'case-study'
is MultiNormEnv-v0 in the authors' case-study configuration (actor, critics, M and phi 64 wide,
B = 512, B_mini = 128, truncation as terminal), the regime where per-operation overhead matters.

Timing: each measurement runs the real script (warm-up steps, then N training steps) and reads the
clock at its first and at its last replay-buffer sample (the script's ReplayBuffer.sample is wrapped
for that), so it times N - 1 whole training steps (action, env step, update, logging) and nothing
of start-up or shut-down. One-shot numbers move by 20% or more on a shared machine, so every
variant is measured --repeats times, interleaved (A, B, C, A, B, C, ...), and the table reports
the median with its range and the ratio of medians to the same script's plain agent. The
measurements run in one worker process per checkout (this one, and --compare's), so that both
checkouts are timed alike and each imports its own alh_wrappers.

The GEMM bound (CPU only) is measured in the same run: every matrix multiply that 20 training
steps issue (one cycle of the periodic work) is recorded and timed alone, on the same clock; their
sum is the time a step would take if it did nothing but its matrix multiplies at this CPU's rate.
The breakdown
(CPU only) profiles --profile-updates training steps with torch.profiler, from the first to the last
replay sample as above, and sorts every operator's own CPU time into a few kinds; "outside
operators" is the profiled wall time that no operator holds (Python, autograd bookkeeping, the
env), measured directly, so the kinds add up to the step and none is negative. What ALH adds to
a step (CPU only) is split into the hypothesis machinery's parts (weak-model step, index draws,
localization, the rollout wrapper), each timed inside a run of the ALH agent; the rest of the
difference to the plain agent is mostly the hypothesis at the networks' inputs.
"""

from __future__ import annotations

import argparse
import collections
import importlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {
    "td3-plain": ("td3_alh", {"hypothesis": False}),
    "td3-alh-g": ("td3_alh", {}),
    "td3-alh-a": ("td3_alh", {"adaptive": True}),
    "ddpg-plain": ("ddpg_alh", {"hypothesis": False}),
    "ddpg-alh-g": ("ddpg_alh", {}),
    "ddpg-alh-a": ("ddpg_alh", {"adaptive": True}),
}
BASELINE = {"td3_alh": "td3-plain", "ddpg_alh": "ddpg-plain"}
if (ROOT / "cleanrl_alh" / "sac_alh.py").exists():
    VARIANTS.update({"sac-plain": ("sac_alh", {"hypothesis": False}), "sac-alh-a": ("sac_alh", {"adaptive": True})})
    BASELINE["sac_alh"] = "sac-plain"
SHAPES = {
    "hopper": {"env_id": "Hopper-v4"},
    "case-study": {"env_id": "MultiNormEnv-v0", "batch_size": 512, "mini_batch_size": 128, "hidden_dim": 64,
                   "hypothesis_hidden_dim": 64, "truncation_as_terminal": True},
}
CYCLE = 20  # one full cycle of the periodic work: policy_frequency = 2, delta_mem = 10
# Operator kinds of the breakdown, matched on the operator name; the rest is "other operators".
KINDS = {
    "matrix multiplies": ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::mv", "aten::addmv"),
    "Adam": ("aten::_fused_adam_", "Optimizer.", "aten::_foreach_"),
    "random numbers": ("aten::random_", "aten::normal_", "aten::uniform_"),
    "elementwise": ("aten::relu", "aten::sigmoid", "aten::tanh", "aten::threshold_backward", "aten::add",
                    "aten::mul", "aten::div", "aten::sub", "aten::clamp", "aten::neg", "aten::mse_loss",
                    "aten::sigmoid_backward", "aten::tanh_backward", "aten::pow", "aten::linalg_vector_norm",
                    "aten::min", "aten::minimum", "aten::amin", "aten::sum", "aten::mean", "aten::rsub"),
    "gathers (localization)": ("aten::_embedding_bag", "aten::embedding_bag", "aten::scatter_add_"),
    "copies and fills": ("aten::copy_", "aten::fill_", "aten::zero_", "aten::cat", "aten::_to_copy",
                         "aten::index", "aten::_index_put_impl_", "aten::clone"),
}


def timed_run(script, flags, warmup, steps, runs_dir, device, on_first=None, on_last=None, clock=time.perf_counter):
    """Run the script for warmup + steps steps; return the seconds (of ``clock``) from its first to its last
    replay sample: steps - 1 whole training steps. ``on_first`` / ``on_last`` run at those two moments."""
    if steps < 2:
        raise ValueError(f"a timed run needs at least 2 training steps, got {steps}")
    args = script.Args(total_timesteps=warmup + steps, learning_starts=warmup, eval_frequency=10**9,
                       progress=False, runs_dir=runs_dir, cuda=device == "cuda", **flags)
    sample, readings = script.ReplayBuffer.sample, []

    def clocked_sample(buffer, batch_size):
        if device == "cuda":
            torch.cuda.synchronize()
        readings.append(clock())
        if len(readings) == 1 and on_first:
            on_first()
        if len(readings) == steps and on_last:
            on_last()
        return sample(buffer, batch_size)

    script.ReplayBuffer.sample = clocked_sample
    try:
        script.main(args)
    finally:
        script.ReplayBuffer.sample = sample
    return readings[-1] - readings[0]


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def worker(root: Path, threads: int, device: str, clock: str) -> None:
    """Answer timing requests (one JSON line each on stdin) with updates/s, using the scripts under ``root`` (which
    Worker puts first on the worker's PYTHONPATH, so that cleanrl_alh and alh_wrappers are that checkout's)."""
    if threads:
        torch.set_num_threads(threads)
    scripts = {}
    with tempfile.TemporaryDirectory() as runs_dir:
        for line in sys.stdin:
            request = json.loads(line)
            name = request["script"]
            if name not in scripts:
                has_script = (root / "cleanrl_alh" / f"{name}.py").exists()
                scripts[name] = importlib.import_module(f"cleanrl_alh.{name}") if has_script else None
            rate = None
            if scripts[name] is not None:
                seconds = timed_run(scripts[name], request["flags"], request["warmup"], request["steps"], runs_dir,
                                    device, clock=CLOCKS[clock])
                rate = (request["steps"] - 1) / seconds
            print(json.dumps({"rate": rate}), flush=True)


class Worker:
    """One worker process that times the scripts of the checkout ``root``: that checkout first on its PYTHONPATH
    and its working directory, so that it imports that checkout's packages, whatever is installed."""

    def __init__(self, root: Path, threads: int, device: str, clock: str):
        command = [sys.executable, __file__, "--worker", str(root), "--threads", str(threads), "--device", device,
                   "--clock", clock]
        path = os.pathsep.join([str(root), *filter(None, [os.environ.get("PYTHONPATH")])])
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=root,
                                        env={**os.environ, "PYTHONPATH": path})

    def rate(self, script, flags, warmup, steps) -> float | None:
        """Updates/s of one run, or None when this checkout has no such script."""
        request = {"script": script, "flags": flags, "warmup": warmup, "steps": steps}
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the benchmark worker of {self.process.args[3]} stopped (see its error above)")
        return json.loads(line)["rate"]

    def close(self):
        self.process.stdin.close()
        self.process.wait()


class MatmulRecorder(TorchDispatchMode):
    """Counts (batch, m, k, n) of every matrix multiply that runs while ``active``, forward and backward."""

    def __init__(self):
        super().__init__()
        self.shapes, self.active = collections.Counter(), False

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if self.active and name in ("mm", "addmm", "bmm", "baddbmm", "mv", "addmv"):
            a, b = args[1:3] if name.startswith("add") or name == "baddbmm" else args[:2]
            if b.dim() == 1:  # matrix-vector
                b = b.unsqueeze(1)
            batch = a.shape[0] if a.dim() == 3 else 1
            self.shapes[(batch, a.shape[-2], a.shape[-1], b.shape[-1])] += 1
        return func(*args, **(kwargs or {}))


def gemm_seconds(batch, m, k, n, clock, budget=0.02) -> float:
    """Seconds of one such product, timed over about ``budget`` seconds of repeats."""
    a, b = torch.randn(batch, m, k), torch.randn(batch, k, n)
    product = torch.bmm if batch > 1 else (lambda x, y: x[0] @ y[0])
    start = clock()
    for _ in range(5):  # warm-up, and a first estimate
        product(a, b)
    repeats = max(10, int(budget / max((clock() - start) / 5, 1e-7)))
    start = clock()
    for _ in range(repeats):
        product(a, b)
    return (clock() - start) / repeats


def gemm_bound(script, flags, warmup, runs_dir, clock) -> tuple[float, float]:
    """(seconds, FLOP) per training step of its matrix multiplies alone, over one cycle of the periodic work."""
    recorder = MatmulRecorder()

    def start():
        recorder.active = True

    def stop():
        recorder.active = False

    with recorder:
        timed_run(script, flags, warmup, CYCLE + 1, runs_dir, "cpu", start, stop)
    seconds = sum(count * gemm_seconds(*shape, clock) for shape, count in recorder.shapes.items())
    flops = sum(count * 2 * b * m * k * n for (b, m, k, n), count in recorder.shapes.items())
    return seconds / CYCLE, flops / CYCLE


def breakdown(script, flags, warmup, steps, runs_dir) -> dict[str, float]:
    """Seconds per training step of each operator kind, and outside operators, from torch.profiler."""
    prof = profile(activities=[ProfilerActivity.CPU])
    wall = timed_run(script, flags, warmup, steps, runs_dir, "cpu", prof.start, prof.stop)
    seconds = collections.Counter()
    for event in prof.key_averages():
        if event.key.startswith(("aten::", "Optimizer.")):
            kind = next((k for k, names in KINDS.items() if event.key.startswith(names)), "other operators")
            seconds[kind] += event.self_cpu_time_total / 1e6
    # Operators' own times do not overlap on one thread, so what is left is time outside them.
    seconds["outside operators"] = wall - sum(seconds.values())
    return {kind: value / (steps - 1) for kind, value in seconds.items()}


# The hypothesis machinery, part by part: what an ALH step adds to the plain agent's step.
ALH_PARTS = {"weak-model step": ("HypothesisModel", "weak_model_update"),
             "index draws": ("HypothesisModel", "localization_indices"),
             "localization": ("HypothesisModel", "localized"),
             "rollout wrapper": ("HypothesisObservationWrapper", "step")}


def alh_parts(script, flags, warmup, steps, runs_dir, clock) -> dict[str, float]:
    """Seconds per training step spent in each of ALH_PARTS, timed inside one run of the script. A part's time
    is its own: the env step inside the rollout wrapper's step is taken out of it."""
    spent, inside, active = collections.Counter(), [], [False]

    def timed(part, method):
        def run(*args, **kwargs):
            if not active[0]:
                return method(*args, **kwargs)
            start = clock()
            inside.append(part)
            try:
                return method(*args, **kwargs)
            finally:
                inside.pop()
                seconds = clock() - start
                spent[part] += seconds
                if inside:
                    spent[inside[-1]] -= seconds
        return run

    import alh_wrappers  # the plug-in the script imported (a checkout's own, first on its path)

    methods = {part: (getattr(alh_wrappers, owner), name) for part, (owner, name) in ALH_PARTS.items()}
    methods["env step"] = (gym.wrappers.RecordEpisodeStatistics, "step")
    originals = {part: getattr(owner, name) for part, (owner, name) in methods.items()}
    for part, (owner, name) in methods.items():
        setattr(owner, name, timed(part, originals[part]))
    try:
        timed_run(script, flags, warmup, steps, runs_dir, "cpu", lambda: active.__setitem__(0, True),
                  lambda: active.__setitem__(0, False), clock)
    finally:
        for part, (owner, name) in methods.items():
            setattr(owner, name, originals[part])
    return {part: spent[part] / (steps - 1) for part in ALH_PARTS}


def spread(rates: list[float]) -> str:
    return f"{statistics.median(rates):.1f} | {min(rates):.1f}-{max(rates):.1f}"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--updates", type=int, default=500, help="timed training steps per measurement (at least 2)")
    parser.add_argument("--repeats", type=int, default=5, help="measurements of each variant, interleaved")
    parser.add_argument("--warmup", type=int, default=1000, help="random steps before the first update")
    parser.add_argument("--profile-updates", type=int, default=200,
                        help="profiled training steps per variant (0: no breakdown; otherwise at least 2)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--device", choices=["cpu", "cuda"], default="cpu",
                        help="where the scripts train; GEMM bound and breakdown are measured on CPU only")
    parser.add_argument("--clock", choices=list(CLOCKS), default="wall",
                        help="'cpu': the worker's CPU time instead of wall time, which other processes on a shared "
                             "machine do not inflate (with --threads 1 on CPU it equals the wall time of an idle "
                             "machine, less the waits)")
    parser.add_argument("--compare", type=Path, metavar="CHECKOUT",
                        help="another checkout of this repo (e.g. a git worktree of an older commit): its scripts "
                             "are measured too, interleaved with this one's")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.worker:
        return worker(opts.worker, opts.threads, opts.device, opts.clock)
    if opts.warmup < 512:
        parser.error("--warmup must be at least 512, the case-study batch size")
    if opts.updates < 2 or opts.repeats < 1:
        parser.error("--updates must be at least 2 and --repeats at least 1")
    if opts.profile_updates == 1 or opts.profile_updates < 0:
        parser.error("--profile-updates must be 0 (no breakdown) or at least 2 (the profile spans its first to "
                     "its last training step)")
    if opts.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: torch sees no CUDA device")
    if opts.clock == "cpu" and (opts.device == "cuda" or opts.threads != 1):
        parser.error("--clock cpu needs --threads 1 on CPU (the GPU's and other threads' time would be missed "
                     "or counted twice)")
    if opts.threads:
        torch.set_num_threads(opts.threads)
    checkouts = {"this": ROOT} | ({"compare": opts.compare.resolve()} if opts.compare else {})
    workers = {label: Worker(root, opts.threads, opts.device, opts.clock) for label, root in checkouts.items()}
    cases = [(shape, variant) for shape in opts.shapes for variant in opts.variants]
    rates = collections.defaultdict(list)
    try:
        # one untimed run per worker first: imports, MuJoCo model compilation and torch's first-call costs
        for w in workers.values():
            script, flags = VARIANTS[opts.variants[0]]
            w.rate(script, {**flags, **SHAPES[opts.shapes[0]]}, opts.warmup, 50)
        for repeat in range(opts.repeats):
            for shape, variant in cases:
                script, flags = VARIANTS[variant]
                for label, w in workers.items():
                    rate = w.rate(script, {**flags, **SHAPES[shape]}, opts.warmup, opts.updates)
                    if rate is not None:
                        rates[label, shape, variant].append(rate)
            print(f"repeat {repeat + 1}/{opts.repeats} done", flush=True)
    finally:
        for w in workers.values():
            w.close()

    bounds, profiles, parts = {}, {}, {}
    scripts = {name: importlib.import_module(f"cleanrl_alh.{name}") for name in {VARIANTS[v][0] for v in opts.variants}}

    def in_process(measure):
        """``measure(script, flags, runs_dir)`` of every case, in this process (CPU only)."""
        results = {}
        with tempfile.TemporaryDirectory() as runs_dir:
            for shape, variant in cases:
                script, flags = scripts[VARIANTS[variant][0]], {**VARIANTS[variant][1], **SHAPES[shape]}
                result = measure(script, flags, runs_dir)
                if result is not None:
                    results[shape, variant] = result
        return results

    if opts.device == "cpu":
        bounds = in_process(lambda script, flags, runs_dir: gemm_bound(script, flags, opts.warmup, runs_dir,
                                                                       CLOCKS[opts.clock]))
        parts = in_process(lambda script, flags, runs_dir: alh_parts(script, flags, opts.warmup, opts.updates,
                                                                     runs_dir, CLOCKS[opts.clock])
                           if flags.get("hypothesis", True) else None)

    def median(label, shape, variant):
        return statistics.median(rates[label, shape, variant]) if rates[label, shape, variant] else None

    print(f"\n{torch.get_num_threads()} torch threads, device {opts.device}, {opts.clock} clock, {opts.repeats} "
          f"interleaved measurements of {opts.updates} updates per variant; updates/s: median | min-max")
    for label, root in checkouts.items():
        print(f"\n{label} checkout: {root}\n")
        print("| shape | variant | updates/s | range | vs plain of same script (ratio of medians) "
              "| MFLOP/update (GEMM) | GEMM-bound updates/s | fraction of GEMM bound |")
        print("|---|---|---|---|---|---|---|---|")
        for shape, variant in cases:
            if not rates[label, shape, variant]:
                continue
            rate = median(label, shape, variant)
            base = median(label, shape, BASELINE[VARIANTS[variant][0]])
            ratio = f"{rate / base:.2f}x" if base else "-"
            gemm = "- | - | -"
            if label == "this" and (shape, variant) in bounds:
                seconds, flops = bounds[shape, variant]
                gemm = f"{flops / 1e6:.0f} | {1 / seconds:.1f} | {rate * seconds:.2f}"
            print(f"| {shape} | {variant} | {spread(rates[label, shape, variant])} | {ratio} | {gemm} |")
    if "compare" in checkouts:
        print("\nthis checkout against --compare (ratio of medians)\n")
        print("| shape | variant | compare updates/s | this updates/s | this / compare |")
        print("|---|---|---|---|---|")
        for shape, variant in cases:
            old, new = median("compare", shape, variant), median("this", shape, variant)
            if old and new:
                print(f"| {shape} | {variant} | {old:.1f} | {new:.1f} | {new / old:.2f}x |")

    alh_rows = [(shape, variant) for shape, variant in parts
                if median("this", shape, BASELINE[VARIANTS[variant][0]]) is not None]
    if alh_rows:
        names = list(ALH_PARTS)
        print("\nWhat ALH adds to a step in this checkout (ms per step; plain and ALH: the medians above; the parts: "
              "timed inside one run of the ALH agent; the rest, by difference: h at the networks' wider inputs, "
              "adaptive actions, the Python around it)\n")
        print("| shape | variant | plain ms | ALH ms | added | " + " | ".join(names) + " | rest |")
        print("|---|---|---|---|---|" + "---|" * (len(names) + 1))
        for shape, variant in alh_rows:
            plain = 1e3 / median("this", shape, BASELINE[VARIANTS[variant][0]])
            alh = 1e3 / median("this", shape, variant)
            cells = [1e3 * parts[shape, variant][name] for name in names]
            print(f"| {shape} | {variant} | {plain:.2f} | {alh:.2f} | {alh - plain:.2f} | "
                  + " | ".join(f"{c:.2f}" for c in cells) + f" | {alh - plain - sum(cells):.2f} |")

    if opts.device == "cpu" and not opts.profile_updates:
        print("\nNo breakdown: --profile-updates 0.")
    if opts.device == "cpu" and opts.profile_updates:
        profiles = in_process(lambda script, flags, runs_dir: breakdown(script, flags, opts.warmup,
                                                                        opts.profile_updates, runs_dir))
    if profiles:
        kinds = [*KINDS, "other operators", "outside operators"]
        print(f"\nWhere a training step's time goes in this checkout (percent of the profiled step; "
              f"{opts.profile_updates} steps under torch.profiler, which adds its own overhead to every operator)\n")
        print("| shape | variant | ms/step (profiled) | " + " | ".join(kinds) + " |")
        print("|---|---|---|" + "---|" * len(kinds))
        for (shape, variant), per_kind in profiles.items():
            total = sum(per_kind.values())
            cells = " | ".join(f"{100 * per_kind.get(k, 0.0) / total:.0f}%" for k in kinds)
            print(f"| {shape} | {variant} | {1e3 * total:.2f} | {cells} |")


if __name__ == "__main__":
    main()
