"""benchmarks/authors_equivalence.py without the authors' code: its argument handling, the mapping of their parameters
onto our layout (checked against their layout's forward pass written out here), the prepared draws, the table, and
td3_alh.main run under the benchmark's patches. With ALH_AUTHORS_CODE set to a checkout of github.com/nbtpj/ALH, one
more test runs the whole comparison at small sizes."""

import copy
import importlib.util
import os
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from cleanrl_alh import td3_alh
from cleanrl_alh.plumbing.model_files import stacked, unstacked
from tests.conftest import ROOT

SPEC = importlib.util.spec_from_file_location("authors_equivalence", ROOT / "benchmarks" / "authors_equivalence.py")
ae = sys.modules["authors_equivalence"] = importlib.util.module_from_spec(SPEC)  # dataclasses look the module up
SPEC.loader.exec_module(ae)
SMALL = ["--weak-steps", "2", "--updates", "3", "--rollout-episodes", "2", "--episode-steps", "20", "--hidden-dim",
         "16", "--batch-size", "8"]


def fails_with(argv, capsys):
    assert ae.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    return err


def test_a_missing_directory_is_one_sentence(tmp_path, capsys):
    err = fails_with(["--authors-code", str(tmp_path / "nowhere")], capsys)
    assert "is not a directory" in err


def test_a_directory_without_their_memtd3_is_one_sentence(tmp_path, capsys):
    err = fails_with(["--authors-code", str(tmp_path)], capsys)
    assert "has no code/online/memTD3.py" in err


@pytest.mark.parametrize(("source", "expected"), [
    ("import a_module_nobody_has\n", "importing .* failed: ModuleNotFoundError: No module named 'a_module_nobody_has'"),
    ("class TD3:\n    pass\n", "defines no memTD3 class"),
])
def test_their_memtd3_that_fails_to_import_or_lacks_the_class_is_one_sentence(tmp_path, capsys, source, expected):
    (tmp_path / "code" / "online").mkdir(parents=True)
    (tmp_path / "code" / "online" / "memTD3.py").write_text(source)
    err = fails_with(["--authors-code", str(tmp_path)], capsys)
    assert re.search(expected, err), err


def test_an_env_id_that_cannot_be_made_is_one_sentence(tmp_path, capsys):
    (tmp_path / "code" / "online").mkdir(parents=True)
    (tmp_path / "code" / "online" / "memTD3.py").write_text("class memTD3:\n    pass\n")
    err = fails_with(["--authors-code", str(tmp_path), "--env-id", "NoSuchTask-v0"], capsys)
    assert "--env-id NoSuchTask-v0 cannot be made" in err


def test_the_command_exits_nonzero_with_one_line_and_no_traceback(tmp_path):
    result = subprocess.run([sys.executable, "benchmarks/authors_equivalence.py", "--authors-code", str(tmp_path)],
                            capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.strip().splitlines() == [
        f"authors_equivalence: --authors-code {tmp_path} has no code/online/memTD3.py: give the root of a checkout of "
        f"github.com/nbtpj/ALH."]


@pytest.mark.parametrize("flags", [[], ["--updates", "0"], ["--batch-size", "3"], ["--episode-steps", "-1"]])
def test_bad_numbers_and_a_missing_authors_code_are_refused_by_the_parser(flags, capsys):
    argv = flags if not flags else ["--authors-code", "x", *flags]
    with pytest.raises(SystemExit) as stop:
        ae.parse_args(argv)
    assert stop.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_the_revision_of_a_folder_outside_git_says_so(tmp_path):
    assert ae.authors_revision(tmp_path) == "unknown (not a git checkout)"


def test_the_first_update_holds_a_weak_model_step_and_an_actor_step():
    for batch_size, first in [(256, 260), (8, 10), (20, 20)]:
        sizes = ae.Sizes(batch_size=batch_size)
        assert sizes.learning_starts == first >= batch_size
        assert first % ae.DELTA_MEM == 0 and first % 2 == 0


def their_layout_forward(state, names, x, last_tanh=False):
    """The three layers of one of their networks on x, ReLU between: their Actor and each Q of their Critic."""
    for n, name in enumerate(names):
        x = F.linear(x, state[f"{name}.weight"], state[f"{name}.bias"])
        x = F.relu(x) if n < 2 else x
    return torch.tanh(x) if last_tanh else x


def random_state(shapes):
    return {key: torch.randn(shape) for key, shape in shapes.items()}


def test_their_critic_reads_s_a_h_and_ours_s_h_a_after_the_mapping_both_give_the_same_q():
    obs, act, hyp, hid = 3, 2, 4, 8
    shapes = {}
    for first in (1, 4):
        shapes |= {f"l{first}.weight": (hid, obs + act + hyp), f"l{first}.bias": (hid,),
                   f"l{first + 1}.weight": (hid, hid), f"l{first + 1}.bias": (hid,),
                   f"l{first + 2}.weight": (1, hid), f"l{first + 2}.bias": (1,)}
    theirs = random_state(shapes)
    qf = td3_alh.TwinQNetwork(obs, act, hyp, hid)
    q1_state, q2_state = ae.critic_states_from_authors(theirs, obs, act)
    qf.load_state_dict(stacked({"qf1": q1_state, "qf2": q2_state}, "qf1", "qf2"))
    s, a, h = torch.randn(5, obs), torch.randn(5, act), torch.randn(5, hyp)
    sah = torch.cat([s, a, h], 1)
    with torch.no_grad():
        torch.testing.assert_close(qf.q(0, s, a, h), their_layout_forward(theirs, ["l1", "l2", "l3"], sah))
        torch.testing.assert_close(qf.q(1, s, a, h), their_layout_forward(theirs, ["l4", "l5", "l6"], sah))
        torch.testing.assert_close(qf(s, a, h)[1], their_layout_forward(theirs, ["l4", "l5", "l6"], sah))


def test_their_actor_maps_onto_ours_with_our_action_buffers_kept():
    obs, act, hyp, hid = 3, 2, 4, 8
    theirs = random_state({"l1.weight": (hid, obs + hyp), "l1.bias": (hid,), "l2.weight": (hid, hid),
                           "l2.bias": (hid,), "l3.weight": (act, hid), "l3.bias": (act,)})
    actor = td3_alh.Actor(obs, gym.spaces.Box(-1.0, 1.0, (act,)), hyp, hid)
    actor.load_state_dict(ae.actor_state_from_authors(theirs, actor.state_dict()))
    s, h = torch.randn(5, obs), torch.randn(5, hyp)
    with torch.no_grad():
        expected = 1.0 * their_layout_forward(theirs, ["l1", "l2", "l3"], torch.cat([s, h], 1), last_tanh=True)
        torch.testing.assert_close(actor(s, h), expected)
    assert actor.action_scale.tolist() == [1.0, 1.0] and actor.action_bias.tolist() == [0.0, 0.0]


def test_their_encoder_decoder_and_h0_become_our_encoder_denoiser_and_h0():
    sizes = ae.Sizes(obs_dim=3, action_dim=2, hidden_dim=8, hypothesis_dim=4)
    model = ae.our_model(sizes)
    mem_state = {key.replace("denoiser", "decoder"): torch.randn_like(value) for key, value in
                 model.state_dict().items() if key != "h0"}
    h0 = torch.randn(4)
    model.load_state_dict(ae.model_state_from_authors(mem_state, h0))  # strict: every key in place
    for key, value in mem_state.items():
        assert torch.equal(model.state_dict()[key.replace("decoder", "denoiser")], value)
    assert torch.equal(model.h0.detach(), h0)


def test_largest_difference_over_state_dicts_and_its_refusal_of_other_keys():
    a = {"w": torch.zeros(2, 2), "b": torch.zeros(2)}
    b = {"w": torch.tensor([[0.0, -3e-7], [0.0, 0.0]]), "b": torch.tensor([1e-8, 0.0])}
    assert ae.largest_difference(a, b) == pytest.approx(3e-7)
    with pytest.raises(ValueError, match="differ in keys"):
        ae.largest_difference(a, {"w": a["w"]})


def test_the_prepared_draws_come_out_in_order_and_out_of_step_draws_are_caught():
    first, second = torch.randn(2, 3), torch.randn(4)
    with ae.handed_draws(normal=[first, second], integers=[torch.tensor([5])], numpy_integers=[7]):
        assert torch.equal(torch.randn_like(torch.zeros(2, 3)), first)
        assert torch.equal(torch.randn_like(torch.zeros(4)), second)
        assert int(torch.randint(1, 9, (1,))) == 5
        assert np.random.randint(1, 9) == 7
    assert torch.randn_like(torch.zeros(3)).shape == (3,)  # the real functions are back
    with pytest.raises(ae.DrawMismatch, match="asked for shape"), ae.handed_draws(normal=[first]):
        torch.randn_like(torch.zeros(3, 2))
    with pytest.raises(ae.DrawMismatch, match=r"integers in \[0, 4\)"), ae.handed_draws(integers=[torch.tensor([5])]):
        torch.randint(0, 4, size=(1,))
    with pytest.raises(ae.DrawMismatch, match="once more than prepared"), ae.handed_draws(numpy_integers=[]):
        np.random.randint(1, 3)
    with pytest.raises(ae.DrawMismatch, match="left unused"), ae.handed_draws(normal=[first]):
        pass


def test_own_count_counts_each_rows_own_index():
    layout = torch.tensor([[0, 0, 1], [2, 1, 1], [0, 1, 2]])
    assert ae.own_count(layout) == pytest.approx(5 / 3)


def test_the_table_gives_a_reason_only_where_a_difference_is_not_zero():
    table = ae.format_table([("critics", 1.9e-7, "float reorder"), ("h'", 0.0, "float reorder")])
    assert table.splitlines() == ["| compared | largest absolute difference | why not zero |", "| --- | --- | --- |",
                                  "| critics | 1.9e-07 | float reorder |", "| h' | 0.0e+00 | - |"]


SIZES = ae.Sizes(hidden_dim=16, batch_size=8, mini_batch_size=4)


@pytest.fixture(scope="module")
def transitions():
    return ae.collect_transitions("HalfCheetah-v4", 40, seed=0)


def our_start():
    torch.manual_seed(0)
    actor = td3_alh.Actor(SIZES.obs_dim, gym.spaces.Box(-1.0, 1.0, (SIZES.action_dim,)), SIZES.hypothesis_dim,
                          SIZES.hidden_dim)
    qf = td3_alh.TwinQNetwork(SIZES.obs_dim, SIZES.action_dim, SIZES.hypothesis_dim, SIZES.hidden_dim)
    critics = tuple(unstacked(qf.state_dict(), "qf1", "qf2").values())
    return {"model": ae.our_model(SIZES).state_dict(), "actor": actor.state_dict(), "critics": critics}


def test_td3_alh_main_under_the_patches_trains_from_the_given_weights_on_the_given_draws(transitions, tmp_path):
    start = our_start()
    records = ae.update_records(transitions, SIZES, 1, torch.Generator().manual_seed(1), lambda draw: draw)
    assert records[0]["weak"] is not None  # global_step 10: a weak-model step and an actor step
    end = ae.our_updates(copy.deepcopy(start), records, SIZES, "HalfCheetah-v4", str(tmp_path))
    assert ae.largest_difference(end["model"], start["model"]) > 0  # M, phi and h_0 took their step
    assert ae.largest_difference(end["actor"], start["actor"]) > 0
    tau = td3_alh.Args().tau
    for key, value in start["actor"].items():  # the targets started from the given weights and moved by tau
        torch.testing.assert_close(end["target_actor"][key], value + tau * (end["actor"][key] - value))
    for ours, given, target in zip(end["critics"], start["critics"], end["target_critics"], strict=True):
        for key, value in given.items():
            torch.testing.assert_close(target[key], value + tau * (ours[key] - value))


def test_td3_alh_main_draws_what_the_benchmark_prepares_and_no_more(transitions, tmp_path):
    records = ae.update_records(transitions, SIZES, 1, torch.Generator().manual_seed(1), lambda draw: draw)
    records[0]["weak"] = None  # as if our script took no weak-model step at global_step 10: its draws are missing
    with pytest.raises(ae.DrawMismatch):
        ae.our_updates(our_start(), records, SIZES, "HalfCheetah-v4", str(tmp_path))


@pytest.mark.skipif(not os.environ.get("ALH_AUTHORS_CODE"), reason="set ALH_AUTHORS_CODE to a checkout of nbtpj/ALH")
def test_the_whole_comparison_against_the_authors_code_agrees(capsys):
    assert ae.main(["--authors-code", os.environ["ALH_AUTHORS_CODE"], *SMALL]) == 0
    out = capsys.readouterr().out
    assert "the two programs agree" in out
    assert out.count("| critics after 3 TD3 updates (1 weak-model, 2 actor steps) |") == 1
