"""torch.compile as a lever for the TD3 update, measured against eager PyTorch in one run.

    python benchmarks/compile_speed.py                 # both shapes, 1000 timed updates each
    python benchmarks/compile_speed.py --updates 200 --shapes case-study

The update is TD3's as td3_alh.py does it (its Actor and QNetwork classes, the twin critics as two
separate QNetworks rather than the script's stacked TwinQNetwork, target policy smoothing, the
delayed actor step, fused Adam, soft target updates) with a hypothesis input of
d_H = 64, on fixed random batches. 'compiled' wraps the critic loss and the actor loss, forward
and backward, in torch.compile (inductor); the optimiser steps stay eager in both. Both variants
start from the same weights and see the same batches and noise, so the table also reports how
far apart their critics are after the timed updates: torch.compile fuses and reorders floating
point operations, so equal numbers are not expected. Shapes: 'hopper' (|s| = 11, |a| = 3, 256
wide, B = 256) and 'case-study' (|s| = |a| = 1, 64 wide, B = 512).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch
import torch.nn.functional as F

from cleanrl_alh import td3_alh

SHAPES = {"hopper": dict(obs_dim=11, action_dim=3, width=256, batch=256),
          "case-study": dict(obs_dim=1, action_dim=1, width=64, batch=512)}
H_DIM = 64


def make_update(td3, shape, compiled):
    """One TD3 update step as td3_alh.py does it, and the first critic (to compare variants)."""
    torch.manual_seed(0)
    space = gym.spaces.Box(-1.0, 1.0, (shape["action_dim"],))
    o, a, w = shape["obs_dim"], shape["action_dim"], shape["width"]
    actor, target_actor = td3.Actor(o, space, H_DIM, w), td3.Actor(o, space, H_DIM, w)
    qf1, qf2, qf1_target, qf2_target = (td3.QNetwork(o, a, H_DIM, w) for _ in range(4))
    q_optimizer = torch.optim.Adam([*qf1.parameters(), *qf2.parameters()], lr=3e-4, fused=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=3e-4, fused=True)
    online = [*qf1.parameters(), *qf2.parameters(), *actor.parameters()]
    targets = [*qf1_target.parameters(), *qf2_target.parameters(), *target_actor.parameters()]

    def critic_loss(s, a, r, s_next, dones, h, noise):
        with torch.no_grad():
            next_a = (target_actor(s_next, h) + (noise * 0.2).clamp(-0.5, 0.5)).clamp(-1.0, 1.0)
            target_q = torch.min(qf1_target(s_next, next_a, h), qf2_target(s_next, next_a, h))
            y = r + (1 - dones) * 0.99 * target_q
        return F.mse_loss(qf1(s, a, h), y) + F.mse_loss(qf2(s, a, h), y)

    def actor_loss(s, h):
        return -qf1(s, actor(s, h), h).mean()

    if compiled:
        critic_loss, actor_loss = torch.compile(critic_loss), torch.compile(actor_loss)

    def update(step, batch):
        loss = critic_loss(*batch)
        q_optimizer.zero_grad()
        loss.backward()
        q_optimizer.step()
        if step % 2 == 0:
            qf1.requires_grad_(False)
            loss = actor_loss(batch[0], batch[5])
            actor_optimizer.zero_grad()
            loss.backward()
            actor_optimizer.step()
            qf1.requires_grad_(True)
            with torch.no_grad():
                torch._foreach_lerp_(targets, online, 0.005)

    return update, qf1


def batches(shape, n):
    g = torch.Generator().manual_seed(1)
    b, o, a = shape["batch"], shape["obs_dim"], shape["action_dim"]
    return [(torch.randn(b, o, generator=g), torch.rand(b, a, generator=g) * 2 - 1, torch.randn(b, 1, generator=g),
             torch.randn(b, o, generator=g), torch.zeros(b, 1), torch.randn(b, H_DIM, generator=g),
             torch.randn(b, a, generator=g)) for _ in range(n)]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    parser.add_argument("--updates", type=int, default=1000, help="timed updates per variant")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    opts = parser.parse_args()
    if opts.updates <= 0:
        parser.error("--updates must be positive")
    torch.set_num_threads(opts.threads)
    rows = []
    for name in opts.shapes:
        shape = SHAPES[name]
        data = batches(shape, 50)
        rates, critics = {}, {}
        for compiled in (False, True):
            update, qf1 = make_update(td3_alh, shape, compiled)
            start = time.perf_counter()
            for step in range(20):  # compilation happens here, for the compiled variant
                update(step, data[step % len(data)])
            first = time.perf_counter() - start
            start = time.perf_counter()
            for step in range(20, 20 + opts.updates):
                update(step, data[step % len(data)])
            rates[compiled] = (opts.updates / (time.perf_counter() - start), first)
            critics[compiled] = torch.cat([p.detach().reshape(-1) for p in qf1.parameters()])
        difference = (critics[True] - critics[False]).abs().max().item()
        rows.append((name, rates, difference))
        print(f"{name}: eager {rates[False][0]:.0f}/s, compiled {rates[True][0]:.0f}/s", flush=True)
    print(f"\n{opts.threads} torch threads, {opts.updates} timed updates per variant\n")
    print("| shape | eager updates/s | compiled updates/s | compiled / eager | first 20 updates (compiled, s) "
          "| max critic weight difference |")
    print("|---|---|---|---|---|---|")
    for name, rates, difference in rows:
        print(f"| {name} | {rates[False][0]:.0f} | {rates[True][0]:.0f} | {rates[True][0] / rates[False][0]:.2f}x "
              f"| {rates[True][1]:.1f} | {difference:.1e} |")


if __name__ == "__main__":
    main()
