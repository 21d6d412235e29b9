"""docs/plugin.md runs as written: its program trains ALH with the hypotheses where its notes say they go, and
its tensor-contract examples print what the page shows."""

import dataclasses
import doctest
import re

import numpy as np
import pytest
import torch

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from tests.conftest import ROOT

PAGE = ROOT / "docs" / "plugin.md"
# Set in the page's Args: 199 agent updates, 19 weak-model updates, 2 evaluation episodes.
TINY = {"total_timesteps": 300, "learning_starts": 100, "batch_size": 32, "mini_batch_size": 16,
        "buffer_size": 1000, "eval_episodes": 2}


def fenced(language):
    """The page's code blocks of ``language``, in order."""
    return re.findall(rf"^```{language}\n(.*?)^```$", PAGE.read_text(), flags=re.S | re.M)


def encoder_and_h0(model):
    return (torch.cat([p.detach().reshape(-1) for p in model.encoder.parameters()]).clone(),
            model.h0.detach().clone())


class Recorder:
    """What the program does with the hypothesis model and its networks, recorded as it runs."""

    def __init__(self, monkeypatch):
        self.wrappers, self.events, self.weak_updates, self.acting = [], [], [], {}
        wrapper_init, localized, weak_model_update = (HypothesisObservationWrapper.__init__,
                                                      HypothesisModel.localized, HypothesisModel.weak_model_update)

        def init(wrapper, *args, **kwargs):
            wrapper_init(wrapper, *args, **kwargs)
            self.wrappers.append(wrapper)

        def record_localized(model, *args, **kwargs):
            h = localized(model, *args, **kwargs)
            self.events.append(("localized", h.clone()))
            return h

        def record_weak_update(model, *args, **kwargs):
            before = encoder_and_h0(model)
            losses = weak_model_update(model, *args, **kwargs)
            self.weak_updates.append((before, encoder_and_h0(model)))
            return losses

        monkeypatch.setattr(HypothesisObservationWrapper, "__init__", init)
        monkeypatch.setattr(HypothesisModel, "localized", record_localized)
        monkeypatch.setattr(HypothesisModel, "weak_model_update", record_weak_update)

    def network_input(self, module, inputs):
        """Forward pre-hook on every module: the first input of the page's Actor and QNetwork is [s, h]."""
        if type(module).__name__ not in ("Actor", "QNetwork"):
            return
        x = inputs[0]
        self.events.append((module, x.detach().clone(), x.requires_grad))
        if len(x) == 1:
            self.check_acting(x[0])

    def check_acting(self, x):
        """An action for one env: h must be the h' of the env acted in (adaptive) or the live h_0 (ALH-g)."""
        (wrapper,) = [w for w in self.wrappers if torch.equal(x[: w.state_dim], torch.as_tensor(w.state))]
        expected = wrapper.hypothesis if wrapper.adaptive else wrapper.model.h0.detach()
        assert torch.equal(x[wrapper.state_dim:], expected), "the actor acted on another h"
        self.acting[wrapper] = self.acting.get(wrapper, 0) + 1


def run_program(monkeypatch, **settings):
    """The page's python blocks as one program, with ``settings`` replacing the defaults of its Args."""
    args_block, *program = fenced("python")
    namespace = {"__name__": "plugin_recipe"}
    exec(compile(args_block, str(PAGE), "exec"), namespace)
    namespace["args"] = dataclasses.replace(namespace["args"], **settings)
    recorder = Recorder(monkeypatch)
    handle = torch.nn.modules.module.register_module_forward_pre_hook(recorder.network_input)
    try:
        exec(compile("\n".join(program), str(PAGE), "exec"), namespace)
    finally:
        handle.remove()
    return namespace, recorder


@pytest.mark.parametrize("adaptive", [True, False], ids=["ALH-a", "ALH-g"])
def test_the_program_trains_alh_with_h_in_every_network_input(monkeypatch, adaptive):
    ns, rec = run_program(monkeypatch, adaptive=adaptive, **TINY)
    args, model = ns["args"], ns["model"]
    obs_dim, b = model.obs_dim, args.batch_size
    updates = range(args.learning_starts + 1, args.total_timesteps)

    # M is trained, by weak_model_update alone: every delta_mem updates, and nothing else moves it in between
    assert len(rec.weak_updates) == sum(step % args.delta_mem == 0 for step in updates) > 0
    (first, _), (_, last) = rec.weak_updates[0], rec.weak_updates[-1]
    assert not torch.equal(first[0], last[0]) and not torch.equal(first[1], last[1])
    states = [state for update in rec.weak_updates for state in update][1:] + [encoder_and_h0(model)]
    for after, before_next in zip(states[::2], states[1::2], strict=True):
        assert all(torch.equal(p, q) for p, q in zip(after, before_next, strict=True))

    # each update draws one localized h, and every network input of that update is [s or s', that same h]
    localized = [event for event in rec.events if event[0] == "localized"]
    assert len(localized) == len(updates)
    fed, h = set(), None
    for event in rec.events:
        if event[0] == "localized":
            h = event[1]
        elif len(event[1]) == b:
            module, x, requires_grad = event
            assert torch.equal(x[:, obs_dim:], h) and not requires_grad  # the same h_i, detached
            fed.add(module)
    networks = {ns[name] for name in ("actor", "qf1", "qf2", "target_actor", "qf1_target", "qf2_target")}
    assert fed == networks

    # acting (checked at each call): ALH-a and evaluation on the adaptive h' of their env, ALH-g on h_0
    training_env, eval_env = rec.wrappers
    assert training_env.adaptive == adaptive and eval_env.adaptive and eval_env.reset_hypothesis
    assert rec.acting[training_env] == args.total_timesteps - args.learning_starts
    assert rec.acting[eval_env] >= args.eval_episodes
    assert len(ns["returns"]) == args.eval_episodes and np.isfinite(ns["returns"]).all()

    # the replay buffer holds the env's s, without h'
    assert ns["rb"].sizes == [obs_dim, model.action_dim, obs_dim, 1, 1]


def test_the_tensor_contract_examples_print_what_the_page_shows():
    examples = doctest.DocTestParser().get_doctest("\n".join(fenced("pycon")), {}, PAGE.name, str(PAGE), 0)
    runner = doctest.DocTestRunner()
    failed, attempted = runner.run(examples)
    assert attempted >= 10 and failed == 0
