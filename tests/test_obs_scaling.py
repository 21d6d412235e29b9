"""--scale-bounded-obs, alike in td3_alh.py, ddpg_alh.py and sac_alh.py: the observation dimensions whose Box has
both bounds finite reach the replay buffer, the actor, the critics and the hypothesis model mapped onto [-1, 1];
unbounded dimensions (all of MuJoCo's) change nothing; saved evaluation states and value curves stay in raw s."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from alh_wrappers import HypothesisModel
from cleanrl_alh.plumbing.evaluation import value_reader
from cleanrl_alh.plumbing.obs_maps import BoundedObsScaling, Inputs, obs_scaling
from envs import VALUE_GRID, value_curve
from tests.conftest import UNAVOIDABLE_CHECK_ENV_WARNINGS, check_env_strict, run_dir_of

TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, hidden_dim=32, eval_frequency=150, eval_episodes=2, log_frequency=50,
            progress=False, cuda=False, torch_threads=1)

def tiny_args(script, tmp_path, **overrides):
    return script.Args(**{**TINY, "runs_dir": str(tmp_path), **overrides})


def test_scaling_maps_each_bounded_dimension_exactly_and_passes_the_others():
    box = gym.spaces.Box(np.array([0.0, -np.inf, -2.0], np.float32), np.array([600.0, np.inf, np.inf], np.float32))
    scaling = BoundedObsScaling(box)
    x = np.array([[0.0, 1e6, -2.0], [600.0, -3.25, 7.0], [450.0, 0.1, 1.0]], np.float32)
    y = scaling(x)
    assert y.dtype == np.float32
    np.testing.assert_array_equal(y, np.array([[-1.0, 1e6, -2.0], [1.0, -3.25, 7.0], [0.5, 0.1, 1.0]], np.float32))
    np.testing.assert_array_equal(scaling.space.low, [-1.0, -np.inf, -2.0])
    np.testing.assert_array_equal(scaling.space.high, [1.0, np.inf, np.inf])
    # the same float32 numbers as (x - c) / h in torch, which sac_alh.py's networks computed before
    torch.testing.assert_close(torch.from_numpy(y), (torch.from_numpy(x) - torch.tensor([300.0, 0.0, 0.0]))
                               / torch.tensor([300.0, 1.0, 1.0]), rtol=0, atol=0)
    states = np.linspace(0, 600, 60001, dtype=np.float32).reshape(-1, 1)
    one_d = BoundedObsScaling(gym.spaces.Box(0, 600, (1,), np.float32))
    assert one_d(states).min() == -1.0 and one_d(states).max() == 1.0
    np.testing.assert_allclose(one_d.raw(one_d(states)), states, rtol=0, atol=3.1e-5)
    # off, or nothing to scale (MuJoCo): no wrapper at all, so every number stays the raw run's
    assert obs_scaling(gym.make("Hopper-v4").observation_space, True) is None
    assert obs_scaling(box, False) is None and isinstance(obs_scaling(box, True), BoundedObsScaling)


def test_scaled_multinorm_and_its_hypothesis_wrapper_pass_check_env():
    from alh_wrappers import HypothesisModel, HypothesisObservationWrapper

    env = gym.make("MultiNormEnv-v0")
    scaled = BoundedObsScaling(env.observation_space).wrap(env)
    check_env_strict(scaled, allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS, skip_render_check=True)
    obs, _ = scaled.reset(seed=3)
    raw, _ = gym.make("MultiNormEnv-v0").reset(seed=3)
    np.testing.assert_array_equal(obs, (raw - 300.0) / 300.0)
    model = HypothesisModel.for_env(scaled, hidden_dim=16)
    check_env_strict(HypothesisObservationWrapper(scaled, model), allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS,
                     skip_render_check=True)


def test_on_mujoco_the_flag_changes_nothing(script, tmp_path):
    common = dict(env_id="Hopper-v4", adaptive=True, save_eval_states=True)
    without = script.main(tiny_args(script, tmp_path / "without", **common, scale_bounded_obs=False))
    with_flag = script.main(tiny_args(script, tmp_path / "with", **common, scale_bounded_obs=True))
    assert without == with_flag
    a, b = (np.load(run_dir_of(tmp_path / k) / "eval_states.npz") for k in ("without", "with"))
    assert all(np.array_equal(a[k], b[k]) for k in a.files)


def recorded_inputs(script, monkeypatch):
    """The largest |s| that reaches the actor and the hypothesis model's encoder M during a run."""
    seen = {"actor": 0.0, "encoder": 0.0}
    # _encode: where every path into M meets (weak-model update, localization, the wrapper's single tuples)
    actor_forward, encode = script.Actor.forward, HypothesisModel._encode

    def actor_spy(self, x, h=None):
        seen["actor"] = max(seen["actor"], float(x[..., :1].abs().max()))
        return actor_forward(self, x, h)

    def encode_spy(self, x):
        seen["encoder"] = max(seen["encoder"], float(x[..., :1].abs().max()))
        return encode(self, x)

    monkeypatch.setattr(script.Actor, "forward", actor_spy)
    monkeypatch.setattr(HypothesisModel, "_encode", encode_spy)
    return seen


@pytest.mark.parametrize("scaled", [True, False])
def test_bounded_states_reach_buffer_networks_and_hypothesis_model_on_minus_one_to_one(script, tmp_path,
                                                                                    monkeypatch, scaled):
    seen = recorded_inputs(script, monkeypatch)
    script.main(tiny_args(script, tmp_path, adaptive=True, scale_bounded_obs=scaled, checkpoint_frequency=300))
    ckpt = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)
    stored = max(float(ckpt["replay_buffer"]["data"][k].abs().max()) for k in ("obs", "next_obs"))
    if scaled:
        assert stored <= 1.0 and seen["actor"] <= 1.0 and seen["encoder"] <= 1.0
    else:  # raw MultiNormEnv states are in the hundreds: the bound above is not trivially true
        assert stored > 10.0 and seen["actor"] > 10.0 and seen["encoder"] > 10.0


def test_saved_states_and_value_curves_stay_in_raw_s(script, tmp_path):
    args = tiny_args(script, tmp_path, scale_bounded_obs=True, save_eval_states=True, save_value_curves=True,
                     checkpoint_frequency=300, eval_frequency=300)
    script.main(args)
    run = run_dir_of(tmp_path)
    with np.load(run / "eval_states.npz") as states:
        first = states["step300_episode0"]
        assert first.min() >= 0.0 and first.max() <= 600.0 and first.max() > 1.0
        # the first state of the first evaluation episode is that of the raw env reset with its seed
        raw_start, _ = gym.make("MultiNormEnv-v0").reset(seed=args.seed + 100_000 + 300)
        np.testing.assert_allclose(first[0], raw_start, rtol=0, atol=3.1e-5)
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    critics = critics_of(script, ckpt)
    scaling = BoundedObsScaling(gym.make("MultiNormEnv-v0").observation_space)
    with np.load(run / "value_curves.npz") as v:
        np.testing.assert_array_equal(v["grid"], VALUE_GRID)  # raw s in [0, 600]
        raw_values, _ = value_curve(critics(scaling), VALUE_GRID)
        np.testing.assert_array_equal(v["raw"][-1], raw_values)  # the critics read the grid scaled ...
        unscaled, _ = value_curve(critics(None), VALUE_GRID)
        assert not np.allclose(v["raw"][-1], unscaled)  # ... which is not what they give on raw states


def critics_of(script, ckpt):
    """A function of the --scale-bounded-obs map: the value-curve reader of the checkpoint's critics."""
    h_dim, width = 64, TINY["hidden_dim"]
    h = ckpt["last_eval_h"]
    cls = script.QNetwork if hasattr(script, "QNetwork") else script.SoftQNetwork
    critics = []
    for key in ("qf1", "qf2"):
        if key in ckpt:
            critics.append(cls(1, 1, h_dim, width))
            critics[-1].load_state_dict(ckpt[key])
    return lambda scaling: value_reader(critics, h, "cpu", scaling)


def test_a_scaled_run_resumes_identically(script, tmp_path):
    common = dict(scale_bounded_obs=True, adaptive=True, eval_frequency=100)
    whole = script.main(tiny_args(script, tmp_path / "whole", **common))
    script.main(tiny_args(script, tmp_path / "part", **common, total_timesteps=200, checkpoint_frequency=200))
    checkpoint = run_dir_of(tmp_path / "part") / "checkpoint.pt"
    resumed = script.main(tiny_args(script, tmp_path / "part", **common, resume=str(checkpoint)))
    assert resumed == whole


def test_evaluate_model_feeds_the_model_scaled_states_as_the_run_did(script, tmp_path):
    script.main(tiny_args(script, tmp_path, scale_bounded_obs=True, adaptive=True, save_model=True))
    model_file = str(next(run_dir_of(tmp_path).glob("*.cleanrl_model")))
    returns = script.evaluate_model(script.Args(evaluate_model=model_file, eval_episodes=3, cuda=False))
    saved = torch.load(model_file, weights_only=True)
    env = gym.make("MultiNormEnv-v0")
    actor = script.Actor(1, env.action_space, 64, TINY["hidden_dim"])
    actor.load_state_dict(saved["actor"])
    model = HypothesisModel(1, 1, hidden_dim=16)
    model.load_state_dict(saved["hypothesis_model"])
    saved_args = script.Args(**{**saved["args"], "eval_episodes": 3})
    scaling = BoundedObsScaling(env.observation_space)
    direct = script.evaluate(actor, model, saved_args, 1 + 200_000, Inputs({}, None, scaling, None))[0]
    raw = script.evaluate(actor, model, saved_args, 1 + 200_000, Inputs({}, None, None, None))[0]
    assert returns == direct and returns != raw
