"""Localized hypotheses, fast versus naive, measured in one run.

    python benchmarks/localization_speed.py [--batch-size 256] [--mini-batch-size 128] [--repeats 50]

Hopper-sized tuples (|s| = 11, |a| = 3, so d_in = 15), M 256 wide, d_H = 64. Both compute the
same B hypotheses from the same index matrix: 'fast' embeds the B rows once and averages the
embeddings at each multiset's indices (HypothesisModel.localized, one embedding_bag gather);
'naive' runs the encoder on the B x B_mini rows of the multisets, as the authors' code did. The
script checks that they agree.
"""

from __future__ import annotations

import argparse
import time

import torch

from alh_wrappers import HypothesisModel


def seconds(fn, repeats):
    for _ in range(3):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--mini-batch-size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=50)
    opts = parser.parse_args()
    torch.manual_seed(0)
    model = HypothesisModel(obs_dim=11, action_dim=3)
    b, b_mini = opts.batch_size, opts.mini_batch_size
    s, a, r = torch.randn(b, 11), torch.randn(b, 3), torch.randn(b)
    indices = model.localization_indices(b, b_mini)
    x = model.tuples(s, a, r)

    def fast():
        with torch.no_grad():
            return model.localized(s, a, r, b_mini, indices)

    def naive():
        with torch.no_grad():
            return model.set_hypothesis(x[indices])  # (B, B_mini, d_in) through the encoder

    error = (fast() - naive()).abs().max().item()
    t_fast, t_naive = seconds(fast, opts.repeats), seconds(naive, opts.repeats)
    print(f"B = {b}, B_mini = {b_mini}, d_in = 15, {torch.get_num_threads()} torch threads, "
          f"max |fast - naive| = {error:.1e}")
    print("| method | ms per batch of hypotheses |")
    print("|---|---|")
    print(f"| fast (B embeddings, gathered) | {t_fast * 1e3:.2f} |")
    print(f"| naive (encoder on B x B_mini rows) | {t_naive * 1e3:.2f} |")
    print(f"| speed-up | {t_naive / t_fast:.0f}x |")


if __name__ == "__main__":
    main()
