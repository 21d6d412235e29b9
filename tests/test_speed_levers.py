"""The cheaper computations of a training step against the direct ones they replace: the twin critics as one
stacked module against two separate QNetworks, the one-gather replay buffer, and the hypothesis model's fused
paths (localization by one gather, one encoder pass for o1 and o2, h folded into phi's first-layer bias, the
single-tuple encoder) against reference computations written out here."""

import copy
import importlib

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from alh_wrappers import normalize
from cleanrl_alh.plumbing.model_files import stacked, unstacked
from tests.conftest import batch, make_model

TOL = dict(atol=1e-5, rtol=1e-5)


@pytest.fixture(scope="module")
def ddpg():
    return importlib.import_module("cleanrl_alh.ddpg_alh")


@pytest.mark.parametrize("h_dim", [0, 8])
def test_twin_critics_equal_two_separate_qnetworks_forward_and_gradients(td3, h_dim):
    torch.manual_seed(0)
    twin = td3.TwinQNetwork(5, 2, h_dim, 32)
    torch.manual_seed(0)  # the twin's initialisation draws as two QNetworks built one after the other
    qf1, qf2 = td3.QNetwork(5, 2, h_dim, 32), td3.QNetwork(5, 2, h_dim, 32)
    for got, want in zip(unstacked(twin.state_dict(), "qf1", "qf2").values(), (qf1.state_dict(), qf2.state_dict()),
                         strict=True):
        assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in got)

    g = torch.Generator().manual_seed(1)
    s, a, y = torch.randn(64, 5, generator=g), torch.randn(64, 2, generator=g), torch.randn(64, 1, generator=g)
    h = torch.randn(64, h_dim, generator=g) if h_dim else None
    values = twin(s, a, h)
    torch.testing.assert_close(values, torch.stack([qf1(s, a, h), qf2(s, a, h)]), **TOL)
    torch.testing.assert_close(twin.q(0, s, a, h), qf1(s, a, h), **TOL)
    torch.testing.assert_close(twin.q(1, s, a, h), qf2(s, a, h), **TOL)

    # the script's critic loss, qf1_loss + qf2_loss written as one mean, against the two losses of CleanRL's TD3
    (2 * F.mse_loss(values, y.expand_as(values))).backward()
    (F.mse_loss(qf1(s, a, h), y) + F.mse_loss(qf2(s, a, h), y)).backward()
    for name, param in twin.named_parameters():
        layer, kind = name.split(".")
        for i, q in enumerate((qf1, qf2)):
            torch.testing.assert_close(param.grad[i], getattr(getattr(q, layer), kind).grad, **TOL)

    # the actor loss reads Q1 alone: its gradient w.r.t. the action is Q1's
    a_req = a.clone().requires_grad_()
    (grad_twin,) = torch.autograd.grad(twin.q(0, s, a_req, h).mean(), a_req)
    (grad_q1,) = torch.autograd.grad(qf1(s, a_req, h).mean(), a_req)
    torch.testing.assert_close(grad_twin, grad_q1, **TOL)


def test_twin_critics_load_qnetwork_state_dicts_and_keep_them_separate(td3):
    torch.manual_seed(0)
    qf1, qf2 = td3.QNetwork(3, 1, 4, 16), td3.QNetwork(3, 1, 4, 16)
    twin = td3.TwinQNetwork(3, 1, 4, 16)
    twin.load_state_dict(stacked({"qf1": qf1.state_dict(), "qf2": qf2.state_dict()}, "qf1", "qf2"))
    saved1, saved2 = unstacked(twin.state_dict(), "qf1", "qf2").values()
    for saved, q in ((saved1, qf1), (saved2, qf2)):
        fresh = td3.QNetwork(3, 1, 4, 16)
        fresh.load_state_dict(saved)  # the model file's layout: what experiments/case_study/run.py loads
        assert all(torch.equal(a, b) for a, b in zip(fresh.state_dict().values(), q.state_dict().values(),
                                                     strict=True))
        assert all(t.is_contiguous() for t in saved.values())
    with torch.no_grad():
        twin.fc2.weight.add_(1.0)
    assert torch.equal(saved1["fc2.weight"], qf1.fc2.weight)  # copies, not views of the live weights


@pytest.mark.parametrize("script_name", ["td3", "ddpg"])
def test_replay_buffer_gathers_rows_and_saves_each_field_on_its_own(request, script_name):
    script = request.getfixturevalue(script_name)
    rb = script.ReplayBuffer(10, 3, 2, "cpu")
    rng = np.random.default_rng(0)
    stored = {name: [] for name in ("obs", "next_obs", "actions", "rewards", "dones")}
    for _ in range(13):  # wraps around the capacity
        row = {"obs": rng.random((1, 3)), "next_obs": rng.random((1, 3)), "actions": rng.random((1, 2)),
               "rewards": rng.random(1), "dones": rng.random(1) < 0.5}
        rb.add(**row)
        for name, value in row.items():
            stored[name].append(np.asarray(value, np.float32).reshape(1, -1))
    expected = {name: torch.as_tensor(np.concatenate(v)[-10:]).roll(3, 0) for name, v in stored.items()}
    torch.manual_seed(4)
    batch = rb.sample(6)
    torch.manual_seed(4)
    idx = torch.randint(10, (6,))  # the same draw as before the buffer held whole rows
    assert set(batch) == set(expected)
    for name, value in expected.items():
        assert torch.equal(batch[name], value[idx]), name
    state = rb.state_dict()
    for name, value in expected.items():
        assert torch.equal(state["data"][name], value) and state["data"][name].is_contiguous()
    restored = script.ReplayBuffer(10, 3, 2, "cpu")
    restored.load_state_dict(state)
    assert torch.equal(restored.rows, rb.rows) and (restored.pos, restored.size) == (rb.pos, rb.size)


# ---------------------------------------------------------------------------------------------
# The hypothesis model's fused paths against the computations written out


def reference_embeddings(model, x):
    return normalize(model.encoder(x))


def test_localized_hypotheses_and_their_gradient_equal_the_multiset_means():
    model = make_model()
    s, a, r = batch(64)
    indices = model.localization_indices(64, 32, generator=torch.Generator().manual_seed(0))
    x = model.tuples(s, a, r)
    h = model.localized(s, a, r, 32, indices, detach=False)
    counts = torch.zeros(64, 64).scatter_add_(1, indices, torch.ones(64, 32))  # the multisets, written out
    expected = counts @ reference_embeddings(model, x) / 32
    torch.testing.assert_close(h, expected, atol=1e-6, rtol=0)
    weights = torch.randn(64, 8, generator=torch.Generator().manual_seed(2))
    grads = torch.autograd.grad((h * weights).sum(), list(model.encoder.parameters()))
    grads_expected = torch.autograd.grad((expected * weights).sum(), list(model.encoder.parameters()))
    for got, want in zip(grads, grads_expected, strict=True):
        torch.testing.assert_close(got, want, **TOL)


def test_single_tuple_encoding_equals_the_batched_encoder():
    model = make_model()
    x = model.tuples(*batch(5))
    for row in x:
        torch.testing.assert_close(model.encode(row), reference_embeddings(model, row[None])[0], atol=1e-6, rtol=0)
    h = torch.randn(8)
    torch.testing.assert_close(model.incremental(h, x[0]), normalize(h + reference_embeddings(model, x[:1])[0]),
                               atol=1e-6, rtol=0)


def test_denoiser_with_h_folded_into_the_bias_equals_phi_on_the_concatenation():
    model = make_model()
    x = model.tuples(*batch(32))
    h = torch.randn(8, requires_grad=True)
    got = model.denoise(x, h)
    want = model.denoiser(torch.cat([x, h.expand(32, -1)], dim=1))
    torch.testing.assert_close(got, want, **TOL)
    params = [h, *model.denoiser.parameters()]
    for g1, g2 in zip(torch.autograd.grad(got.square().sum(), params), torch.autograd.grad(want.square().sum(), params),
                      strict=True):
        torch.testing.assert_close(g1, g2, **TOL)


def reference_weak_model_update(model, s, a, r):
    """Eq. 5 and the h_0 step as docs/design.md#weak-model-step writes them: M run on o1 and o2 apart, phi on
    [x + noise, h]."""
    x = model.tuples(s, a, r)
    k = int(torch.randint(1, len(x) - 1, (1,)))

    def distance(x, h):
        spread = x.amax(dim=0) - x.amin(dim=0)
        noisy = x + torch.randn_like(x) * (model.noise_scale * spread)
        recovered = model.denoiser(torch.cat([noisy, h.expand(len(x), -1)], dim=1))
        # the authors' mean squared error over all entries, or Eq. 4's L2 norm per tuple, averaged
        return F.mse_loss(recovered, x) if model.distance == "mse" else (recovered - x).norm(dim=-1).mean()

    h1 = reference_embeddings(model, x[:k]).mean(dim=0)
    h2 = normalize(reference_embeddings(model, x[k:]).mean(dim=0) + h1.detach())
    h0 = model.h0.detach()
    loss = distance(x[:k], h1) + distance(x, h2) - model.sigma * (F.mse_loss(h1, h0) + F.mse_loss(h2, h0))
    model.optimizer.zero_grad()
    loss.backward()
    model.optimizer.step()
    d0 = distance(x, model.h0)
    (model.h0.grad,) = torch.autograd.grad(d0, [model.h0])
    model.h0_optimizer.step()
    return loss.detach(), d0.detach()


@pytest.mark.parametrize("sigma, distance", [(1.0, "mse"), (0.37, "l2")])
def test_weak_model_update_equals_the_reference_computation(sigma, distance):
    model = make_model(learning_rate=1e-2, h0_learning_rate=1e-2, sigma=sigma, distance=distance)
    reference = copy.deepcopy(model)
    for step in range(5):
        s, a, r = batch(64, seed=step)
        torch.manual_seed(10 + step)
        losses = model.weak_model_update(s, a, r)
        torch.manual_seed(10 + step)  # the same split and the same noise
        loss, d0 = reference_weak_model_update(reference, s, a, r)
        assert losses["weak_model_loss"].item() == pytest.approx(loss.item(), abs=1e-5)
        assert losses["h0_distance"].item() == pytest.approx(d0.item(), abs=1e-5)
        total = losses["distance_h1"] + losses["distance_h2"] - sigma * losses["diversity"]
        assert losses["weak_model_loss"].item() == pytest.approx(total.item(), abs=1e-6)
    for (name, got), want in zip(model.named_parameters(), reference.parameters(), strict=True):
        torch.testing.assert_close(got, want, **TOL, msg=name)
