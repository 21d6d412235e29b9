import csv
import json

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch

from experiments.offline import collect, d4rl, minari_writer
from experiments.offline import make_datasets as md
from experiments.offline.minari_writer import MADE_WITH
from tests.conftest import ROOT

# One tiny build of every kind: medium is searched over two chunks of 300 steps (its target is never
# reached that fast), the expert is one chunk further, every collected dataset holds 200 transitions.
TINY = ["--envs", "Hopper-v4", "--kinds", "random", "medium", "medium-replay", "expert", "medium-expert",
        "--size", "200", "--chunk", "300", "--learning-starts", "256", "--max-medium-steps", "600",
        "--expert-steps", "900", "--namespace", "alh-test"]


@pytest.fixture
def datasets_root(tmp_path, monkeypatch):
    root = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def assert_replays(env_id, seed, episodes):
    """Every episode is what the env gives for its actions: observations (the last one the true
    final observation), rewards and flags; only the very last step may be cut by the size limit."""
    env = gym.make(env_id)
    for k, episode in enumerate(episodes):
        obs, _ = env.reset(seed=seed if k == 0 else None)
        np.testing.assert_array_equal(episode.observations[0], obs)
        for t, action in enumerate(episode.actions):
            obs, reward, terminated, truncated, _ = env.step(action)
            np.testing.assert_array_equal(episode.observations[t + 1], obs)
            assert episode.rewards[t] == reward and episode.terminations[t] == terminated
            cut = k == len(episodes) - 1 and t == len(episode.actions) - 1 and not terminated
            assert episode.truncations[t] == (truncated or cut)
        assert len(episode.observations) == len(episode.actions) + 1
    env.close()


def assert_same_episodes(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for name in ("observations", "actions", "rewards", "terminations", "truncations"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)


def tiny_episodes(n_steps=(3, 2), obs_dim=11, act_dim=3, seed=0):
    rng = np.random.default_rng(seed)
    return [collect.Episode(rng.normal(size=(t + 1, obs_dim)), rng.uniform(-1, 1, (t, act_dim)).astype(np.float32),
                       rng.normal(size=t), np.eye(1, t, t - 1, dtype=bool)[0], np.zeros(t, bool)) for t in n_steps]


def test_collection_replays_exactly_with_true_final_observations():
    # Pendulum never terminates: a 200-step episode truncated by its time limit, then one cut at 300.
    pendulum = collect.collect_episodes("Pendulum-v1", 300, seed=3)
    assert [len(e.actions) for e in pendulum] == [200, 100]
    assert pendulum[0].truncations[-1] and pendulum[1].truncations[-1] and not pendulum[0].truncations[:-1].any()
    assert not np.array_equal(pendulum[0].observations[-1], pendulum[1].observations[0])  # s_T, not the reset
    assert_replays("Pendulum-v1", 3, pendulum)
    hopper = collect.collect_episodes("Hopper-v4", 140, seed=7)
    assert sum(len(e.actions) for e in hopper) == 140 and sum(e.terminations[-1] for e in hopper) == len(hopper) - 1
    assert hopper[-1].truncations[-1] and not hopper[-1].terminations[-1]  # cut at the size limit
    assert_replays("Hopper-v4", 7, hopper)


def test_written_dataset_round_trips_through_minari(datasets_root):
    episodes = collect.collect_episodes("Hopper-v4", 140, seed=7)
    made_with = {"kind": "random", "seed": 7, "policy": {"training_steps": 0}}
    minari_writer.write_dataset("alh-test/hopper/random-v0", episodes, "Hopper-v4", algorithm_name="uniform random",
                     description="a test dataset", made_with=made_with)
    dataset = minari.load_dataset("alh-test/hopper/random-v0")
    assert dataset.total_episodes == len(episodes) and dataset.total_steps == 140
    assert_same_episodes(collect.episodes_of(dataset), episodes)
    meta = dataset.storage.metadata
    assert (meta["ref_min_score"], meta["ref_max_score"]) == d4rl.REF_RETURNS["Hopper-v4"]
    assert meta["algorithm_name"] == "uniform random" and meta["description"] == "a test dataset"
    assert meta[MADE_WITH] == made_with
    assert dataset.recover_environment().spec.id == "Hopper-v4"
    assert minari.get_normalized_score(dataset, np.array([d4rl.REF_RETURNS["Hopper-v4"][1]]))[0] == pytest.approx(1.0)
    assert list(minari.list_local_datasets()) == ["alh-test/hopper/random-v0"]


def test_split_replay_buffer_boundaries_flags_and_final_observations():
    a, b, c = (np.arange(4)[:, None] + 10.0 * k + np.zeros((1, 2)) for k in (1, 2, 3))  # three episodes' states
    rows = [  # (obs, next_obs, done): A terminates after 3 steps, B is cut by the time limit after 2, C by the end
        (a[0], a[1], 0), (a[1], a[2], 0), (a[2], a[3], 1),
        (b[0], b[1], 0), (b[1], b[2], 0),  # next_obs b[2] is B's true final state; the next row starts at c[0]
        (c[0], c[1], 0), (c[1], c[2], 0),
    ]
    data = {"obs": np.array([r[0] for r in rows]), "next_obs": np.array([r[1] for r in rows]),
            "actions": np.arange(7.0)[:, None], "rewards": np.arange(7.0)[:, None] / 10,
            "dones": np.array([[r[2]] for r in rows], np.float32)}
    episodes = collect.split_replay_buffer(data)
    assert [len(e.actions) for e in episodes] == [3, 2, 2]
    for episode, states in zip(episodes, (a, b[:3], c[:3]), strict=True):
        np.testing.assert_array_equal(episode.observations, states)
    assert [e.terminations.tolist() for e in episodes] == [[False, False, True], [False, False], [False, False]]
    assert [e.truncations.tolist() for e in episodes] == [[False, False, False], [False, True], [False, True]]
    np.testing.assert_array_equal(np.concatenate([e.actions for e in episodes])[:, 0], np.arange(7.0))
    np.testing.assert_array_equal(np.concatenate([e.rewards for e in episodes]), np.arange(7.0) / 10)
    # a buffer that ends on a termination ends with a terminated episode, not a truncated one
    data["dones"][-1] = 1
    last = collect.split_replay_buffer(data)[-1]
    assert last.terminations.tolist() == [False, True] and not last.truncations.any()


def test_a_failed_write_leaves_no_dataset_and_no_temporary_folder(datasets_root, monkeypatch):
    first = tiny_episodes(seed=0)
    minari_writer.write_dataset("alh-test/hopper/random-v0", first, "Hopper-v4", algorithm_name="a", description="d",
                     made_with={})
    real = minari.create_dataset_from_buffers

    def writes_then_fails(*args, **kwargs):
        real(*args, **kwargs)  # the whole dataset is on disk, in the temporary folder
        raise OSError("disk full")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", writes_then_fails)
    for name, overwrite in [("alh-test/hopper/medium-v0", False), ("alh-test/hopper/random-v0", True)]:
        with pytest.raises(OSError, match="disk full"):
            minari_writer.write_dataset(name, tiny_episodes(seed=1), "Hopper-v4", algorithm_name="a", description="d",
                             made_with={}, overwrite=overwrite)
        assert not list(datasets_root.glob(".*"))
    assert list(minari.list_local_datasets()) == ["alh-test/hopper/random-v0"]
    assert_same_episodes(collect.episodes_of(minari.load_dataset("alh-test/hopper/random-v0")), first)  # kept intact
    with pytest.raises(FileExistsError):
        minari_writer.write_dataset("alh-test/hopper/random-v0", first, "Hopper-v4", algorithm_name="a",
                                    description="d", made_with={})


def test_presets_ids_and_scores():
    small = md.parse_args(["--preset", "small"])
    assert (small.envs, small.kinds, small.size, small.max_medium_steps, small.chunk, small.learning_starts) == (
        ["Hopper-v4"], ["random", "medium", "medium-replay"], 100_000, 300_000, 10_000, 10_000)
    assert small.namespace == "alh-small" and small.work_dir == ROOT / "experiments/results/datasets_work/small"
    big = md.parse_args(["--preset", "d4rl", "--size", "5000"])
    assert big.envs == ["Hopper-v4", "HalfCheetah-v4", "Walker2d-v4"] and big.kinds == d4rl.KINDS
    assert (big.size, big.expert_steps, big.max_medium_steps, big.learning_starts) == (5000, 10**6, 10**6, 25_000)
    assert md.parse_args(["--kinds", "medium-expert"]).kinds == ["medium", "expert", "medium-expert"]
    assert d4rl.dataset_id("alh-small", "HalfCheetah-v4", "medium-replay") == "alh-small/halfcheetah/medium-replay-v0"
    assert d4rl.normalised_score("Walker2d-v4", 4592.3) == pytest.approx(100)
    assert d4rl.normalised_score("Hopper-v4", -20.272305) == pytest.approx(0)


@pytest.mark.parametrize("argv, message", [
    (["--size", "0"], "--size must be positive"),
    (["--medium-fraction", "1.5"], "--medium-fraction must be in [0, 1]"),
    (["--behaviour-noise", "nan"], "--behaviour-noise must be non-negative"),
    (["--chunk", "7000"], "must be multiples of --chunk"),
    (["--expert-steps", "100000"], "--expert-steps (100000) must be at least --max-medium-steps"),
    (["--learning-starts", "100"], "--learning-starts (100) must be at least"),
    (["--max-medium-steps", "2000000", "--expert-steps", "2000000"], "at most td3_alh.py's replay buffer size"),
    (["--namespace", "bad name!"], "is not a Minari namespace"),
    (["--envs", "Ant-v4"], "invalid choice: 'Ant-v4'"),
])
def test_bad_flags_give_one_sentence(capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        md.parse_args(argv)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("python -m experiments.offline.make_datasets: error: ") and message in error


def test_tiny_build_of_every_kind_reruns_and_reuses(tmp_path, datasets_root, capsys):
    work = tmp_path / "work"
    lines = md.main([*TINY, "--work-dir", str(work)])
    out = capsys.readouterr().out
    assert "the medium target 1078.1 was never reached by 600 steps" in out
    assert [line.split(":")[0] for line in lines] == [f"alh-test/hopper/{k}-v0" for k in d4rl.KINDS]
    loaded = {k: minari.load_dataset(f"alh-test/hopper/{k}-v0") for k in d4rl.KINDS}
    episodes = {k: collect.episodes_of(d) for k, d in loaded.items()}
    for kind in ("random", "medium", "expert"):
        assert loaded[kind].total_steps == 200
    assert loaded["medium-replay"].total_steps == 600 and loaded["medium-expert"].total_steps == 400
    assert f"{loaded['random'].total_episodes} episodes, 200 transitions" in lines[0]

    # random: exactly what the env gives for the stored actions, from the kind's seed
    assert_replays("Hopper-v4", collect.collection_seed(1, "random"), episodes["random"])
    # medium: the chosen policy (kept in the work folder) with its noise, collected again, is the dataset
    policy = collect.load_policy(work / "Hopper-v4" / "medium.cleanrl_model", "Hopper-v4")
    seed = collect.collection_seed(1, "medium")
    assert_same_episodes(episodes["medium"], collect.collect_episodes("Hopper-v4", 200, seed, policy, 0.1))
    # medium-replay: the run's whole buffer at the medium policy, split into its episodes
    buffer = torch.load(work / "Hopper-v4" / "medium_replay.pt", weights_only=True)
    assert buffer["size"] == 600
    assert_same_episodes(episodes["medium-replay"], collect.split_replay_buffer(
        {k: v.numpy() for k, v in buffer["data"].items()}))
    assert sum(e.terminations.sum() for e in episodes["medium-replay"]) == buffer["data"]["dones"].sum()
    # medium-expert: the medium episodes, then the expert ones
    assert_same_episodes(episodes["medium-expert"], episodes["medium"] + episodes["expert"])

    (run,) = (work / "Hopper-v4" / "runs").iterdir()
    with open(run / "eval.csv", newline="") as f:
        evaluations = {int(r["step"]): float(r["mean"]) for r in csv.DictReader(f)}
    assert sorted(evaluations) == [300, 600, 900]  # one run, resumed chunk after chunk
    made = {k: d.storage.metadata for k, d in loaded.items()}
    for kind, meta in made.items():
        assert (meta["ref_min_score"], meta["ref_max_score"]) == d4rl.REF_RETURNS["Hopper-v4"]
        assert meta[MADE_WITH]["kind"] == kind and meta[MADE_WITH]["seed"] == 1
        assert meta["algorithm_name"] == ("uniform random" if kind == "random" else md.TD3_NAME)
    medium_policy = made["medium"][MADE_WITH]["policy"]
    assert medium_policy["training_steps"] == 600 and medium_policy["reached"] is False
    assert medium_policy["evaluation_return"] == pytest.approx(evaluations[600])
    assert made["expert"][MADE_WITH]["policy"]["training_steps"] == 900
    assert made["medium"][MADE_WITH]["behaviour_noise"] == 0.1 and made["medium"][MADE_WITH]["size"] == 200
    assert made["medium-expert"][MADE_WITH]["policy"] == {"medium": medium_policy,
                                                             "expert": made["expert"][MADE_WITH]["policy"]}
    assert "600 training steps" in made["medium"]["description"]
    state = json.loads((work / "Hopper-v4" / "state.json").read_text())
    assert state["trained_steps"] == 900 and state["medium"]["step"] == 600 and state["expert"]["step"] == 900

    # a repeated command skips every dataset and trains nothing
    log = (work / "Hopper-v4" / "log.txt").read_text()
    assert md.main([*TINY, "--work-dir", str(work)]) == lines
    assert capsys.readouterr().out.count("exists, skipped") == 5
    assert (work / "Hopper-v4" / "log.txt").read_text() == log
    # a lost dataset is made again from the kept medium policy, without training, identically
    minari.delete_dataset("alh-test/hopper/medium-v0")
    md.main([*TINY, "--work-dir", str(work), "--kinds", "medium"])
    assert (work / "Hopper-v4" / "log.txt").read_text() == log
    assert_same_episodes(collect.episodes_of(minari.load_dataset("alh-test/hopper/medium-v0")), episodes["medium"])
