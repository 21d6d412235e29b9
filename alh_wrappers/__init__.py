"""The ALH plug-in (Appendix B, Algorithm 3): hypothesis model, weak-model learning, localized
hypotheses, adaptive rollout. It knows nothing about the learning agent that uses it."""

from alh_wrappers.model import NORM_EPS, HypothesisModel, normalize
from alh_wrappers.stand_in import StandInHypothesis, stand_in_hypothesis
from alh_wrappers.wrapper import HypothesisObservationWrapper, split_observation

__all__ = ["NORM_EPS", "HypothesisModel", "HypothesisObservationWrapper", "StandInHypothesis", "normalize",
           "split_observation", "stand_in_hypothesis"]
