import copy
import io

import numpy as np
import pytest
import torch

from alh_wrappers import HypothesisModel, normalize
from tests.conftest import batch, make_model


def test_normalize_uses_eps_floor():
    x = torch.tensor([[3.0, 4.0], [0.003, 0.004]])
    out = normalize(x)
    torch.testing.assert_close(out[0], torch.tensor([0.6, 0.8]))
    torch.testing.assert_close(out[1], torch.tensor([0.003, 0.004]) / 0.03)  # |x| = 0.005 < eps


def test_encoder_shape_matches_spec():
    m = HypothesisModel(obs_dim=11, action_dim=3)
    kinds = [type(layer).__name__ for layer in m.encoder]
    assert kinds == ["Linear", "Sigmoid", "Linear", "Sigmoid", "Linear"]
    assert (m.encoder[0].in_features, m.encoder[0].out_features, m.encoder[4].out_features) == (15, 256, 64)
    assert (m.denoiser[0].in_features, m.denoiser[4].out_features) == (15 + 64, 15)
    assert torch.equal(m.h0.detach(), torch.zeros(64))


def test_set_hypothesis_is_order_invariant_and_batched():
    m = make_model()
    x = m.tuples(*batch())
    perm = torch.randperm(len(x), generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(m.set_hypothesis(x), m.set_hypothesis(x[perm]), atol=1e-6, rtol=0)
    sets = x.reshape(4, 16, -1)
    torch.testing.assert_close(m.set_hypothesis(sets)[2], m.set_hypothesis(x[32:48]), atol=1e-6, rtol=0)


def test_set_hypothesis_is_mean_of_unit_embeddings_with_norm_at_most_one():
    m = make_model()
    x = m.tuples(*batch())
    unit = m.encode(x)
    torch.testing.assert_close(unit.norm(dim=-1), torch.ones(len(x)), atol=1e-5, rtol=0)
    h = m.set_hypothesis(x.reshape(8, 8, -1))
    torch.testing.assert_close(h, unit.reshape(8, 8, -1).mean(dim=1))
    assert (h.norm(dim=-1) <= 1 + 1e-6).all()


def test_incremental_rule_gives_unit_norm():
    m = make_model()
    x = m.tuples(*batch())
    h = m.set_hypothesis(x[:10])
    h_inc = m.incremental(h, x[10:30])  # a set
    torch.testing.assert_close(h_inc, normalize(h + m.set_hypothesis(x[10:30])))
    assert h_inc.norm().item() == pytest.approx(1.0, abs=1e-5)
    # one tuple per hypothesis, batched, as in adaptive rollout of a vector env
    hs = torch.randn(5, 8)
    out = m.incremental(hs, x[:5])
    torch.testing.assert_close(out, normalize(hs + m.encode(x[:5])))
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(5), atol=1e-5, rtol=0)


def test_localized_multisets_contain_their_own_sample():
    m = make_model()
    idx = m.localization_indices(64, 32, generator=torch.Generator().manual_seed(0))
    assert idx.shape == (64, 32)
    assert torch.equal(idx[:, 0], torch.arange(64))
    assert idx.min() >= 0 and idx.max() < 64
    with pytest.raises(ValueError, match="mini_batch_size"):
        m.localization_indices(64, 65)


def test_fast_localization_equals_naive_on_same_indices():
    m = make_model()
    s, a, r = batch(64)
    idx = m.localization_indices(64, 32)
    fast = m.localized(s, a, r, 32, indices=idx)
    x = m.tuples(s, a, r)
    naive = torch.stack([m.set_hypothesis(x[row]) for row in idx])  # the encoder on B x B_mini rows
    torch.testing.assert_close(fast, naive, atol=1e-6, rtol=0)
    assert not fast.requires_grad


def test_no_detach_and_no_localization_switches():
    m = make_model()
    s, a, r = batch(64)
    h = m.localized(s, a, r, 32, detach=False)
    assert h.requires_grad
    h.sum().backward()
    assert m.encoder[0].weight.grad is not None and m.encoder[0].weight.grad.abs().sum() > 0
    single = m.localized(s, a, r, 32, localization=False)
    torch.testing.assert_close(single, m.set_hypothesis(m.tuples(s, a, r)).expand(64, -1))


def test_diversity_term_pushes_hypotheses_away_from_h0(monkeypatch):
    m = make_model(sigma=1.0, learning_rate=1e-2)
    s, a, r = batch(64)
    x = m.tuples(s, a, r)
    # Only the diversity term remains: the steps must move M(o) away from h_0, which starts at M(o).
    monkeypatch.setattr(m, "reconstruction_distance", lambda x, h: (h * 0).sum())
    with torch.no_grad():
        m.h0.copy_(m.set_hypothesis(x))
    before = (m.set_hypothesis(x) - m.h0).norm().item()
    for _ in range(20):
        losses = m.weak_model_update(s, a, r)
    assert losses["weak_model_loss"].item() < 0  # minus sigma times a positive diversity
    assert losses["diversity"].item() > 0
    assert (m.set_hypothesis(x) - m.h0).norm().item() > before + 0.1


def test_h0_update_changes_h0_and_nothing_else():
    m = make_model(h0_learning_rate=1e-2)
    x = m.tuples(*batch())
    others = copy.deepcopy({k: v for k, v in m.state_dict().items() if k != "h0"})
    h0_before = m.h0.detach().clone()
    distance = m.h0_update(x)
    assert distance.ndim == 0 and not distance.requires_grad
    assert not torch.equal(m.h0.detach(), h0_before)
    for name, value in m.state_dict().items():
        if name != "h0":
            assert torch.equal(value, others[name]), name
    assert all(p.grad is None for p in m.denoiser.parameters())


def test_weak_model_update_returns_detached_losses():
    m = make_model()
    losses = m.weak_model_update(*batch())
    assert set(losses) == {"weak_model_loss", "distance_h1", "distance_h2", "diversity", "h0_distance", "h0_norm"}
    for value in losses.values():
        assert value.ndim == 0 and not value.requires_grad
    total = losses["distance_h1"] + losses["distance_h2"] - losses["diversity"]
    assert losses["weak_model_loss"].item() == pytest.approx(total.item(), abs=1e-6)
    with pytest.raises(ValueError, match="at least 3"):
        m.weak_model_update(*batch(2))


@pytest.mark.parametrize("distance", ["mse", "l2"])
def test_weak_model_learning_lowers_reconstruction_distance(distance):
    m = make_model(learning_rate=3e-3, distance=distance)
    s, a, r = batch(256)
    x = m.tuples(s, a, r)

    def mean_distance():
        torch.manual_seed(123)  # the same noise before and after
        with torch.no_grad():
            return sum(m.reconstruction_distance(x, m.set_hypothesis(x)).item() for _ in range(10)) / 10

    before = mean_distance()
    torch.manual_seed(0)
    for _ in range(300):
        m.weak_model_update(s, a, r)
    after = mean_distance()
    assert after < 0.5 * before, (before, after)


def test_state_dict_and_optimizer_state_dict_round_trip_restores_training_exactly():
    m = make_model()
    for _ in range(5):
        m.weak_model_update(*batch())
    restored = HypothesisModel(obs_dim=3, action_dim=2, hypothesis_dim=8, hidden_dim=16)
    buffer = io.BytesIO()
    # through bytes, as a checkpoint file would
    torch.save({"model": m.state_dict(), "optimizers": m.optimizer_state_dict()}, buffer)
    buffer.seek(0)
    saved = torch.load(buffer)
    restored.load_state_dict(saved["model"])
    restored.load_optimizer_state_dict(saved["optimizers"])
    x = m.tuples(*batch(seed=9))
    torch.testing.assert_close(restored.set_hypothesis(x), m.set_hypothesis(x), atol=0, rtol=0)
    torch.testing.assert_close(restored.h0, m.h0, atol=0, rtol=0)
    assert restored.optimizer.state_dict()["state"][0]["step"] == m.optimizer.state_dict()["state"][0]["step"]
    torch.manual_seed(5)
    a = m.weak_model_update(*batch(seed=4))
    torch.manual_seed(5)
    b = restored.weak_model_update(*batch(seed=4))  # identical only if both optimisers' states were restored
    for key in a:
        assert a[key].item() == b[key].item(), key
    torch.testing.assert_close(restored.h0, m.h0, atol=0, rtol=0)


def test_state_dict_keeps_torchs_contract_and_files_of_the_older_layout_still_load():
    m = make_model()
    for _ in range(3):
        m.weak_model_update(*batch())
    state = m.state_dict()
    # torch's contract: one flat mapping of the parameters, no optimiser inside; a parent module sees the same
    assert set(state) == {name for name, _ in m.named_parameters()} and all(torch.is_tensor(v) for v in state.values())
    parent = torch.nn.Module()
    parent.hyp = m
    assert {k.removeprefix("hyp.") for k in parent.state_dict()} == set(state)
    # the layout of files written before: {"parameters", "optimizer", "h0_optimizer"} loads, optimisers included
    older = {"parameters": state, **m.optimizer_state_dict()}
    restored = HypothesisModel(obs_dim=3, action_dim=2, hypothesis_dim=8, hidden_dim=16)
    restored.load_state_dict(older)
    torch.testing.assert_close(restored.h0, m.h0, atol=0, rtol=0)
    assert restored.h0_optimizer.state_dict()["state"][0]["step"] == 3


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="hypothesis_dim"):
        HypothesisModel(3, 2, hypothesis_dim=0)
    with pytest.raises(ValueError, match="distance"):
        HypothesisModel(3, 2, distance="cosine")
    with pytest.raises(ValueError, match="sigma"):
        HypothesisModel(3, 2, sigma=-1)


def test_for_env_reads_spaces_and_refuses_discrete_actions():
    import gymnasium as gym

    import envs  # noqa: F401

    m = HypothesisModel.for_env(gym.make("MultiNormEnv-v0"), hidden_dim=8)
    assert (m.obs_dim, m.action_dim, m.input_dim) == (1, 1, 3)
    with pytest.raises(TypeError, match="Box action space"):
        HypothesisModel.for_env(gym.make("CartPole-v1"))


# ---------------------------------------------------------------------------------------------
# The tensor contract (docs/plugin.md): numpy arrays are converted, tensors used as they are, the rest refused


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_numpy_inputs_give_the_same_results_as_the_equivalent_tensors(dtype):
    m = make_model()
    s, a, r = batch(64)
    s_np, a_np, r_np = (v.numpy().astype(dtype) for v in (s, a, r))
    x = m.tuples(s, a, r)
    assert torch.equal(m.tuples(s_np, a_np, r_np), x) and torch.equal(m.tuples(s_np, a_np, r_np[:, None]), x)
    assert torch.equal(m.tuples(s_np[::-1], a_np[::-1], r_np[::-1]), x.flip(0))  # negative strides too
    assert torch.equal(m.encode(x.numpy().astype(dtype)), m.encode(x))
    assert torch.equal(m.set_hypothesis(x.numpy().astype(dtype)), m.set_hypothesis(x))
    h = torch.randn(8)
    assert torch.equal(m.incremental(h.numpy().astype(dtype), x[0].numpy().astype(dtype)), m.incremental(h, x[0]))
    indices = m.localization_indices(64, 32)
    from_numpy = m.localized(s_np, a_np, r_np, 32, indices.numpy())
    assert from_numpy.dtype == torch.float32 and torch.equal(from_numpy, m.localized(s, a, r, 32, indices))

    twin = copy.deepcopy(m)
    torch.manual_seed(3)
    got = m.weak_model_update(s_np, a_np, r_np)
    torch.manual_seed(3)
    want = twin.weak_model_update(s, a, r)
    assert all(torch.equal(got[key], want[key]) for key in want)
    assert all(torch.equal(p, q) for p, q in zip(m.parameters(), twin.parameters(), strict=True))


def test_integer_rewards_in_numpy_are_converted():
    m = make_model()
    s, a, _ = batch(64)
    r = np.arange(64) % 3 - 1  # int64, e.g. a +1 / 0 / -1 reward
    assert torch.equal(m.tuples(s, a, r), m.tuples(s, a, torch.as_tensor(r, dtype=torch.float32)))


def test_tensors_of_the_model_dtype_and_device_are_used_as_they_are():
    m = make_model()
    s, a, r = batch()
    assert all(got is given for got, given in zip(m._inputs(s=s, a=a, r=r), (s, a, r), strict=True))  # no copy


S, A, R = batch(64)  # make_model's shapes: |s| = 3, |a| = 2, so tuples have 6 values; d_H = 8


@pytest.mark.parametrize("call, error, fragments", [
    (lambda m: m.tuples(S[:, :2], A, R), ValueError, ["s must have shape (B, 3)", "without h'", "got (64, 2)"]),
    (lambda m: m.weak_model_update(S[0], A, R), ValueError, ["s must have shape (B, 3)", "got (3,)"]),
    (lambda m: m.localized(S, A[:10], R, 32), ValueError, ["a must have shape (B, 2) = (64, 2)", "got (10, 2)"]),
    (lambda m: m.weak_model_update(S, A, R[:, None, None]), ValueError,
     ["r must have shape (B,) or (B, 1) = (64,) or (64, 1)", "got (64, 1, 1)"]),
    (lambda m: m.localized(S, A, R[:1], 32), ValueError, ["r must have shape (B,) or (B, 1)", "got (1,)"]),
    (lambda m: m.localized(S.double(), A, R, 32), TypeError,
     ["s must be a torch.float32 tensor", "got a torch.float64 tensor", ".to(torch.float32)"]),
    (lambda m: m.weak_model_update(S, A.to("meta"), R), ValueError,
     ["a must be on the model's device cpu", "got a tensor on meta", ".to('cpu')"]),
    (lambda m: m.tuples(S, A, R.tolist()), TypeError,
     ["r must be a torch.float32 tensor or a numpy array", "got list"]),
    (lambda m: m.tuples(S, A, R.numpy() > 0), TypeError, ["r must be", "got a numpy array of bool"]),
    (lambda m: m.encode(torch.rand(5, 4)), ValueError, ["x must have shape (..., 6)", "got (5, 4)"]),
    (lambda m: m.set_hypothesis(torch.rand(6)), ValueError, ["x must have shape (..., n, 6)", "got (6,)"]),
    (lambda m: m.incremental(torch.rand(7), torch.rand(6)), ValueError, ["h must have shape (..., 8)", "got (7,)"]),
    (lambda m: m.incremental(torch.rand(5, 8), torch.rand(4, 6)), ValueError,
     ["x must be one tuple per hypothesis, shape (5, 6), or one set per hypothesis, shape (5, n, 6)", "got (4, 6)"]),
    (lambda m: m.incremental(torch.rand(8), np.zeros(6, dtype=object)), TypeError, ["x must be", "of object"]),
    (lambda m: m.localized(S, A, R, 32, torch.zeros(64, 16, dtype=torch.int64)), ValueError,
     ["indices must have shape (B, mini_batch_size) = (64, 32)", "got (64, 16)"]),
    (lambda m: m.localized(S, A, R, 32, torch.zeros(64, 32)), TypeError,
     ["indices must be a torch.int64 tensor", "got a torch.float32 tensor"]),
    (lambda m: m.localized(S, A, R, 32, np.zeros((64, 32))), TypeError,
     ["indices must be a torch.int64 tensor or a numpy array of integers", "got a numpy array of float64"]),
    (lambda m: m.localized(S, A, R, 65), ValueError, ["mini_batch_size must be in [1, batch size 64]", "got 65"]),
    (lambda m: m.localization_indices(64, 32.0), TypeError, ["mini_batch_size must be an integer", "got 32.0"]),
])
def test_wrong_inputs_get_one_sentence_naming_the_argument(call, error, fragments):
    with pytest.raises(error) as caught:
        call(make_model())
    message = str(caught.value)
    assert "\n" not in message and message.endswith(".") and ". " not in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
