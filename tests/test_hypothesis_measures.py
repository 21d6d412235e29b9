"""experiments.case_study.measures: the measures of what a hypothesis carries, on a model built to be constant and
on one built to vary, with exact expectations."""

import math

import torch

from alh_wrappers import HypothesisModel
from experiments.case_study.measures import angle_degrees, embedding_measures, hypothesis_measures, spread


def tuples(states):
    s = torch.as_tensor(states, dtype=torch.float32).reshape(-1, 1)
    return torch.cat([s, torch.zeros_like(s), torch.zeros_like(s)], dim=1)  # [s, a = 0, r = 0]


def built_model(vary: bool) -> HypothesisModel:
    """M's embedding: +e1 for s > 300 and -e1 below when ``vary`` (every sigmoid saturated to 0 or 1 exactly in
    float32), else +e1 for every tuple (its first layer reads nothing)."""
    model = HypothesisModel(1, 1, hypothesis_dim=4, hidden_dim=2)
    first, second, last = model.encoder[0], model.encoder[2], model.encoder[4]
    with torch.no_grad():
        for layer in (first, second, last):
            layer.weight.zero_()
            layer.bias.zero_()
        if vary:
            first.weight[0, 0], first.bias[0] = 1.0, -300.0  # z = s - 300: |z| >= 50 on the states below
        else:
            first.bias[0] = 100.0
        second.weight[0, 0], second.bias[0] = 100.0, -50.0  # sigmoid(+-50): exactly 1 or 0 in float32
        last.weight[0, 0], last.bias[0] = 2.0, -1.0  # +1 or -1 on the first dimension, 0 on the others
        model.h0.copy_(torch.tensor([0.0, 1.0, 0.0, 0.0]))
    return model


STATES = [0.0, 100.0, 200.0, 250.0, 350.0, 400.0, 500.0, 600.0]  # half below 300, half above


def test_spread_of_equal_and_of_opposite_vectors():
    assert spread(torch.ones(5, 3)) == {"mean_norm": math.sqrt(3), "rms_to_mean": 0.0, "max_distance": 0.0}
    assert spread(torch.tensor([[1.0, 0.0], [-1.0, 0.0]])) == {"mean_norm": 0.0, "rms_to_mean": 1.0,
                                                                "max_distance": 2.0}


def test_a_constant_model_has_one_embedding():
    m = embedding_measures(built_model(vary=False), tuples(STATES))
    # unit 0's z = 100 at every tuple; unit 1's z = 0 (weight and bias zero) never saturates
    assert m == {"saturated_share": 0.5, "saturated_units": 0.5, "embedding_mean_norm": 1.0,
                 "embedding_max_distance": 0.0}


def test_a_varying_model_spreads_its_embeddings():
    m = embedding_measures(built_model(vary=True), tuples(STATES))
    assert m == {"saturated_share": 0.5, "saturated_units": 0.5, "embedding_mean_norm": 0.0,
                 "embedding_max_distance": 2.0}


def test_hypothesis_measures_of_the_two_models():
    batch = tuples(STATES * 4)  # 32 tuples
    episode = [torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])]
    constant = hypothesis_measures(built_model(vary=False), tuples(STATES), batch, 8, episode,
                                   torch.Generator().manual_seed(0))
    assert constant["localized_mean_norm"] == 1.0
    assert constant["localized_rms_to_mean"] == constant["localized_max_distance"] == 0.0
    assert constant["h0_norm"] == 1.0 and constant["h0_angle_to_localized"] == 90.0
    assert constant["adaptive_max_distance"] == math.sqrt(2) and constant["adaptive_all_mean_norm"] == math.sqrt(0.5)
    assert constant["adaptive_later_max_distance"] == 0.0  # one h' after the first: nothing moves
    varying = hypothesis_measures(built_model(vary=True), tuples(STATES), batch, 8, episode,
                                  torch.Generator().manual_seed(0))
    # each localized h is the mean of 8 embeddings of +-e1: some multisets have more of one sign than the other
    assert varying["localized_max_distance"] > 0.5 and varying["localized_mean_norm"] < 1.0
    assert varying["embedding_mean_norm"] == 0.0


def test_angle_degrees():
    assert angle_degrees(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 2.0])) == 90.0
    assert angle_degrees(torch.tensor([1.0, 0.0]), torch.tensor([3.0, 0.0])) == 0.0
    assert angle_degrees(torch.tensor([1.0, 0.0]), torch.tensor([-1.0, 0.0])) == 180.0
    assert math.isnan(angle_degrees(torch.zeros(2), torch.ones(2)))
