"""td3_alh.py --stand-in-hypothesis: plain TD3 given ALH's input width, its d_H extra inputs fed h = 0 or one fixed
random unit vector (the case study's width controls, docs/case_study.md)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401  (registers MultiNormEnv-v0)
from cleanrl_alh.plumbing.errors import ConfigError
from tests.conftest import read_eval_csv, run_dir_of
from tests.test_td3_alh import cli, tiny_args


def built(td3, tmp_path, **flags):
    torch.manual_seed(0)
    args = tiny_args(td3, tmp_path, hypothesis=False, **flags)
    return td3.build_agent(args, 1, gym.make("MultiNormEnv-v0").action_space, "cpu")


def test_stand_ins_widen_the_first_layers_with_the_same_initial_weights(td3, tmp_path):
    plain_actor, plain_qf = built(td3, tmp_path)
    zero_actor, zero_qf = built(td3, tmp_path, stand_in_hypothesis="zero")
    const_actor, const_qf = built(td3, tmp_path, stand_in_hypothesis="constant")
    assert plain_actor.fc1.weight.shape == (256, 1) and zero_actor.fc1.weight.shape == (256, 65)
    assert plain_qf.fc1_weight.shape == (2, 256, 2) and zero_qf.fc1_weight.shape == (2, 256, 66)
    # the constant is drawn from a generator of its own: both controls start from the same weights
    for a, b in [(zero_actor, const_actor), (zero_qf, const_qf)]:
        for (name, x), y in zip(a.named_parameters(), b.parameters(), strict=True):
            assert torch.equal(x, y), name
    assert torch.count_nonzero(zero_actor.stand_in) == 0
    assert torch.linalg.vector_norm(const_actor.stand_in).item() == pytest.approx(1.0, abs=1e-6)
    assert torch.equal(const_actor.stand_in, const_qf.stand_in)
    other_seed = td3.build_agent(tiny_args(td3, tmp_path, hypothesis=False, stand_in_hypothesis="constant", seed=2),
                                 1, gym.make("MultiNormEnv-v0").action_space, "cpu")[0]
    assert not torch.equal(other_seed.stand_in, const_actor.stand_in)


def test_h_zero_computes_plain_functions_of_s_and_a(td3, tmp_path):
    actor, qf = built(td3, tmp_path, stand_in_hypothesis="zero")
    s, a = torch.rand(5, 1) * 600, torch.rand(5, 1) * 12 - 6
    # the same network without the extra columns, which a zero h multiplies away
    plain_actor, plain_qf = built(td3, tmp_path)
    with torch.no_grad():
        plain_actor.load_state_dict({**actor.state_dict(), "fc1.weight": actor.fc1.weight[:, :1]}, strict=False)
        plain_qf.fc1_weight.copy_(qf.fc1_weight[:, :, [0, 65]])
        for name in ("fc1_bias", "fc2_weight", "fc2_bias", "fc3_weight", "fc3_bias"):
            getattr(plain_qf, name).copy_(getattr(qf, name))
        torch.testing.assert_close(actor(s), plain_actor(s))
        torch.testing.assert_close(qf(s, a), plain_qf(s, a))
        torch.testing.assert_close(qf.q2(s, a), plain_qf.q2(s, a))


def test_constant_h_run_saves_its_constant_and_evaluates_from_the_model_file(td3, tmp_path):
    args = tiny_args(td3, tmp_path, hypothesis=False, stand_in_hypothesis="constant", save_value_curves=True)
    rows = td3.main(args)
    saved = torch.load(run_dir_of(tmp_path) / "td3_alh.cleanrl_model", weights_only=True)
    h = saved["actor"]["stand_in"]
    assert h.shape == (1, 64) and torch.equal(saved["qf1"]["stand_in"], h)
    assert torch.equal(saved["target_actor"]["stand_in"], h)
    model_file = run_dir_of(tmp_path) / "td3_alh.cleanrl_model"
    returns = td3.evaluate_model(td3.Args(evaluate_model=str(model_file), eval_episodes=2, cuda=False,
                                          seed=args.seed + 7))
    assert len(returns) == 2 and np.isfinite(returns).all() and len(rows) == 3
    # the evaluation reads the constant from the file: another unit h in its place gives other returns
    other = torch.nn.functional.normalize(torch.randn(1, 64, generator=torch.Generator().manual_seed(5)), dim=1)
    for net in ("actor", "qf1", "qf2", "target_actor", "qf1_target", "qf2_target"):
        if "stand_in" in saved[net]:
            saved[net]["stand_in"] = other
    torch.save(saved, tmp_path / "other.cleanrl_model")
    again = td3.evaluate_model(td3.Args(evaluate_model=str(model_file), eval_episodes=2, cuda=False,
                                        seed=args.seed + 7))
    changed = td3.evaluate_model(td3.Args(evaluate_model=str(tmp_path / "other.cleanrl_model"), eval_episodes=2,
                                          cuda=False, seed=args.seed + 7))
    assert np.array_equal(again, returns) and not np.array_equal(changed, returns)


def test_a_resumed_constant_h_run_gives_the_same_evaluations(td3, tmp_path):
    common = dict(hypothesis=False, stand_in_hypothesis="constant", total_timesteps=400, learning_starts=150,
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
