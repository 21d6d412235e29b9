"""td3_alh.py --stand-in-hypothesis: plain TD3 given ALH's input width, its d_H extra inputs fed h = 0 or one fixed
random unit vector by a hypothesis source of its own (alh_wrappers.stand_in.StandInHypothesis), or plain networks
started as the constant h's (the case study's width controls, docs/case_study.md)."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401  (registers MultiNormEnv-v0)
from alh_wrappers.stand_in import StandInHypothesis, fold_constant_h, stand_in_hypothesis
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.hypotheses import hypothesis_source
from cleanrl_alh.plumbing.model_files import current_layout
from tests.conftest import read_eval_csv, run_dir_of
from tests.test_td3_alh import cli, tiny_args


def source(td3, tmp_path, **flags):
    """The hypothesis source td3_alh.main builds for these flags (plain TD3 with a stand-in h)."""
    args = tiny_args(td3, tmp_path, hypothesis=False, **flags)
    return hypothesis_source(args, 1, 1, "cpu")


def networks(td3, h_dim, seed=0):
    torch.manual_seed(seed)
    return td3.Actor(1, gym.make("MultiNormEnv-v0").action_space, h_dim), td3.TwinQNetwork(1, 1, h_dim)


def test_a_stand_in_is_a_hypothesis_source_of_its_own_and_the_networks_hold_none(td3, tmp_path):
    assert source(td3, tmp_path) is None
    zero = source(td3, tmp_path, stand_in_hypothesis="zero")
    constant = source(td3, tmp_path, stand_in_hypothesis="constant")
    assert isinstance(zero, StandInHypothesis) and torch.count_nonzero(zero.h0) == 0 and zero.h0.shape == (64,)
    assert torch.linalg.vector_norm(constant.h0).item() == pytest.approx(1.0, abs=1e-6)
    assert not torch.equal(source(td3, tmp_path, stand_in_hypothesis="constant", seed=2).h0, constant.h0)
    for kind in ("start-only", "bias-step"):  # plain agents once started: no source
        assert source(td3, tmp_path, stand_in_hypothesis=kind) is None
    # the source has the hypothesis model's interface and returns its fixed h everywhere
    s, a, r = torch.rand(5, 1), torch.rand(5, 1), torch.rand(5, 1)
    assert constant.weak_model_update(s, a, r) == {} and constant.localization_indices(5, 2) is None
    assert torch.equal(constant.localized(s, a, r, 2), constant.h0.expand(5, -1))
    assert torch.equal(constant.incremental(constant.h0, torch.rand(3)), constant.h0)
    # the reference networks take [s, h] and nothing else
    actor, qf = networks(td3, 64)
    assert not [name for name, _ in [*actor.named_buffers(), *qf.named_buffers()] if "stand_in" in name]


def test_h_zero_computes_plain_functions_of_s_and_a(td3, tmp_path):
    actor, qf = networks(td3, 64)
    h = source(td3, tmp_path, stand_in_hypothesis="zero").h0.expand(5, -1)
    s, a = torch.rand(5, 1) * 600, torch.rand(5, 1) * 12 - 6
    # the same network without the extra columns, which a zero h multiplies away
    plain_actor, plain_qf = networks(td3, 0)
    with torch.no_grad():
        plain_actor.load_state_dict({**actor.state_dict(), "fc1.weight": actor.fc1.weight[:, :1]})
        plain_qf.load_state_dict({**qf.state_dict(), "fc1.weight": qf.fc1.weight[:, :, [0, 65]]})
        torch.testing.assert_close(actor(s, h), plain_actor(s))
        torch.testing.assert_close(qf(s, a, h), plain_qf(s, a))
        torch.testing.assert_close(qf.q(1, s, a, h), plain_qf.q(1, s, a))


def test_constant_h_run_saves_its_constant_and_evaluates_from_the_model_file(td3, tmp_path):
    args = tiny_args(td3, tmp_path, hypothesis=False, stand_in_hypothesis="constant", save_value_curves=True)
    rows = td3.main(args)
    model_file = run_dir_of(tmp_path) / "td3_alh.cleanrl_model"
    saved = torch.load(model_file, weights_only=True)
    h = saved["hypothesis_model"]["h0"]  # the source's state, as a hypothesis model's
    assert h.shape == (64,) and torch.equal(h, stand_in_hypothesis("constant", 64, args.seed).reshape(-1))
    assert torch.equal(saved["last_eval_h"], h)  # what the value curves and the evaluations read
    assert not [net for net in saved.values() if isinstance(net, dict) and "stand_in" in net]
    returns = td3.evaluate_model(td3.Args(evaluate_model=str(model_file), eval_episodes=2, cuda=False,
                                          seed=args.seed + 7))
    assert len(returns) == 2 and np.isfinite(returns).all() and len(rows) == 3
    # the evaluation reads the constant from the file: another unit h in its place gives other returns
    other = torch.nn.functional.normalize(torch.randn(64, generator=torch.Generator().manual_seed(5)), dim=0)
    torch.save({**saved, "hypothesis_model": {"h0": other}}, tmp_path / "other.cleanrl_model")
    changed = td3.evaluate_model(td3.Args(evaluate_model=str(tmp_path / "other.cleanrl_model"), eval_episodes=2,
                                          cuda=False, seed=args.seed + 7))
    assert not np.array_equal(changed, returns)
    # a file of the layout before the stand-in left the networks (h inside each, no last h') reads the same
    old = {key: value for key, value in saved.items() if key != "hypothesis_model"}
    old.update({key: {**saved[key], "stand_in": h.reshape(1, -1)} for key in
                ("actor", "qf1", "qf2", "target_actor", "qf1_target", "qf2_target")}, last_eval_h=None)
    torch.save(old, tmp_path / "old.cleanrl_model")
    again = td3.evaluate_model(td3.Args(evaluate_model=str(tmp_path / "old.cleanrl_model"), eval_episodes=2,
                                        cuda=False, seed=args.seed + 7))
    assert np.array_equal(again, returns)
    assert current_layout(old).keys() == saved.keys() and torch.equal(current_layout(old)["last_eval_h"], h)


@pytest.mark.parametrize("kind", ["constant", "bias-step"])
def test_a_resumed_stand_in_run_gives_the_same_evaluations(td3, tmp_path, kind):
    common = dict(hypothesis=False, stand_in_hypothesis=kind, total_timesteps=400, learning_starts=150,
                  save_model=False)
    td3.main(tiny_args(td3, tmp_path / "full", **common))
    td3.main(tiny_args(td3, tmp_path / "half", **{**common, "total_timesteps": 250, "checkpoint_frequency": 250}))
    half = run_dir_of(tmp_path / "half")
    td3.main(tiny_args(td3, tmp_path / "half", **common, resume=str(half / "checkpoint.pt")))
    assert read_eval_csv(half) == read_eval_csv(run_dir_of(tmp_path / "full"))


def test_a_stand_in_beside_hypotheses_is_one_clear_sentence(td3, tmp_path):
    with pytest.raises(ConfigError, match="--stand-in-hypothesis is a control for plain TD3: add --no-hypothesis"):
        td3.check_args(tiny_args(td3, tmp_path, stand_in_hypothesis="zero"))
    result = cli("--env-id", "MultiNormEnv-v0", "--stand-in-hypothesis", "sometimes", "--total-timesteps", "10")
    assert result.returncode != 0 and "Traceback" not in result.stderr


def test_the_plug_in_s_stand_ins_are_none_zero_or_one_seeded_unit_vector_that_leaves_the_global_stream_alone():
    from alh_wrappers import stand_in_hypothesis

    assert stand_in_hypothesis("none", 8, seed=1) is None
    assert torch.equal(stand_in_hypothesis("zero", 8, seed=1), torch.zeros(1, 8))
    torch.manual_seed(0)
    before = torch.get_rng_state()
    h = stand_in_hypothesis("constant", 8, seed=3)
    assert torch.equal(torch.get_rng_state(), before)
    assert h.shape == (1, 8) and torch.linalg.vector_norm(h).item() == pytest.approx(1.0, abs=1e-6)
    assert torch.equal(h, stand_in_hypothesis("constant", 8, seed=3))
    assert not torch.equal(h, stand_in_hypothesis("constant", 8, seed=4))


def test_the_folded_controls_start_as_the_constant_h_agent_of_the_seed_at_plain_width(td3, tmp_path):
    const_actor, const_qf = networks(td3, 64)
    h = source(td3, tmp_path, stand_in_hypothesis="constant").h0
    actor, qf = copy.deepcopy(const_actor), copy.deepcopy(const_qf)
    before = torch.get_rng_state()
    fold_constant_h([actor.fc1, qf.fc1], 1, h)
    assert torch.equal(torch.get_rng_state(), before)  # the fold draws nothing
    assert actor.fc1.weight.shape == (256, 1) and qf.fc1.weight.shape == (2, 256, 2)
    s, a = torch.rand(7, 1) * 600, torch.rand(7, 1) * 12 - 6
    hs = h.expand(7, -1)
    with torch.no_grad():
        torch.testing.assert_close(actor(s), const_actor(s, hs))
        torch.testing.assert_close(qf(s, a), const_qf(s, a, hs))
        torch.testing.assert_close(qf.q(1, s, a), const_qf.q(1, s, a, hs))
        # the folded bias is W_h h + b; every other weight is the constant-h agent's
        torch.testing.assert_close(actor.fc1.bias, const_actor.fc1.bias + const_actor.fc1.weight[:, 1:] @ h)
        assert torch.equal(qf.fc1.weight, const_qf.fc1.weight[:, :, [0, 65]])
        assert torch.equal(actor.fc2.weight, const_actor.fc2.weight) and torch.equal(qf.fc3.bias, const_qf.fc3.bias)


def test_bias_step_gives_the_first_biases_k_times_the_learning_rate_and_start_only_does_not(td3, tmp_path,
                                                                                               monkeypatch):
    made = []
    real_adam = torch.optim.Adam
    monkeypatch.setattr(td3.torch.optim, "Adam", lambda *a, **kw: made.append(real_adam(*a, **kw)) or made[-1])
    for kind in ("start-only", "bias-step"):
        made.clear()
        rows = td3.main(tiny_args(td3, tmp_path / kind, hypothesis=False, stand_in_hypothesis=kind, save_model=True))
        assert [r["step"] for r in rows] == [100, 200, 300]
        q_optimizer, actor_optimizer = made
        lrs = [[g["lr"] for g in opt.param_groups] for opt in (q_optimizer, actor_optimizer)]
        if kind == "start-only":
            assert lrs == [[3e-4], [3e-4]]
            continue
        from alh_wrappers import stand_in_hypothesis

        k = 1 + float(stand_in_hypothesis("constant", 64, seed=1).abs().sum())
        assert 4 < k < 10  # about 1 + 64 * E|N(0, 1/64)| = 1 + 8 sqrt(2 / pi)
        assert lrs == [[3e-4, pytest.approx(k * 3e-4)], [3e-4, pytest.approx(k * 3e-4)]]
        assert [p.shape for p in q_optimizer.param_groups[1]["params"]] == [(2, 256)]
        assert [p.shape for p in actor_optimizer.param_groups[1]["params"]] == [(256,)]
    # the model file is a plain TD3's: its actor evaluates like any other
    model_file = run_dir_of(tmp_path / "bias-step") / "td3_alh.cleanrl_model"
    saved = torch.load(model_file, weights_only=True)
    assert saved["actor"]["fc1.weight"].shape == (256, 1) and "hypothesis_model" not in saved
    returns = td3.evaluate_model(td3.Args(evaluate_model=str(model_file), eval_episodes=2, cuda=False, seed=8))
    assert len(returns) == 2 and np.isfinite(returns).all()


def train_both_ways(bias_rate_factor: float, steps: int = 3000):
    """A layer fed [x, h] with h constant, and its folded copy whose bias learns at ``bias_rate_factor`` times Adam's
    rate, trained side by side on one regression: (largest difference of the effective first-layer biases, of the
    weights on x, of the outputs; how far the effective bias moved)."""
    from alh_wrappers.stand_in import fold_into_bias, stand_in_hypothesis

    torch.manual_seed(0)
    d_x, d_h, width, lr = 3, 64, 16, 1e-3
    h, columns = stand_in_hypothesis("constant", d_h, seed=11), slice(d_x, d_x + d_h)
    wide = torch.nn.Sequential(torch.nn.Linear(d_x + d_h, width), torch.nn.Tanh(), torch.nn.Linear(width, 1))
    narrow = torch.nn.Sequential(torch.nn.Linear(d_x, width), torch.nn.Tanh(), torch.nn.Linear(width, 1))
    with torch.no_grad():
        weight, start_bias = fold_into_bias(wide[0].weight, wide[0].bias, columns, h)
        narrow[0].weight.copy_(weight)
        narrow[0].bias.copy_(start_bias)
        narrow[2].load_state_dict(wide[2].state_dict())
    wide_opt = torch.optim.Adam(wide.parameters(), lr=lr)
    rest = [p for p in narrow.parameters() if p is not narrow[0].bias]
    narrow_opt = torch.optim.Adam([{"params": rest}, {"params": [narrow[0].bias], "lr": bias_rate_factor * lr}], lr=lr)
    x = torch.randn(256, d_x)
    y = torch.sin(3 * x[:, :1]) + x[:, 1:2] * x[:, 2:3]
    wide_x = torch.cat([x, h.expand(len(x), -1)], 1)
    for _ in range(steps):
        for net, opt, inputs in ((wide, wide_opt, wide_x), (narrow, narrow_opt, x)):
            opt.zero_grad()
            torch.nn.functional.mse_loss(net(inputs), y).backward()
            opt.step()
    with torch.no_grad():
        effective_bias = fold_into_bias(wide[0].weight, wide[0].bias, columns, h)[1]
        return ((narrow[0].bias - effective_bias).abs().max().item(),
                (narrow[0].weight - wide[0].weight[:, :d_x]).abs().max().item(),
                (narrow(x) - wide(wide_x)).abs().max().item(), (effective_bias - start_bias).abs().max().item())


def test_a_folded_bias_at_k_times_adam_s_rate_follows_the_constant_h_layer_for_thousands_of_steps():
    """The reason for bias-step: under Adam, W_h h + b moves k = 1 + sum |h_i| times as far as b alone, so the two
    layers stay together (up to Adam's epsilon and float32 rounding), and at Adam's usual rate they part."""
    from alh_wrappers.stand_in import bias_step_factor, stand_in_hypothesis

    k = bias_step_factor(stand_in_hypothesis("constant", 64, seed=11))
    bias_gap, weight_gap, output_gap, moved = train_both_ways(k)
    assert moved > 1.0  # the effective biases travelled far ...
    assert bias_gap < 1e-3 * moved and weight_gap < 5e-3 and output_gap < 1e-2  # ... and together
    usual_bias_gap, usual_weight_gap, usual_output_gap, _ = train_both_ways(1.0)
    assert usual_bias_gap > 100 * bias_gap and usual_weight_gap > 100 * weight_gap and usual_output_gap > 0.1


def test_fold_into_bias_keeps_the_other_columns_of_one_or_stacked_layers():
    from alh_wrappers.stand_in import fold_into_bias

    weight = torch.arange(2 * 3 * 5, dtype=torch.float32).reshape(2, 3, 5)
    bias = torch.ones(2, 3)
    h = torch.tensor([[1.0, -2.0]])
    kept, folded = fold_into_bias(weight, bias, slice(1, 3), h)
    assert torch.equal(kept, weight[:, :, [0, 3, 4]])
    assert torch.equal(folded, bias + weight[:, :, 1] - 2 * weight[:, :, 2])
    kept_one, folded_one = fold_into_bias(weight[0], bias[0], slice(1, 3), h)
    assert torch.equal(kept_one, kept[0]) and torch.equal(folded_one, folded[0])
