"""--save-eval-states, alike in td3_alh.py, ddpg_alh.py and sac_alh.py: every evaluation episode's raw states, the
action executed at each of its steps and, for an agent with hypotheses, the norm of the h' that chose it."""

import numpy as np
import pytest

from experiments.shared.runs import read_eval_states
from tests.conftest import episode_states, run_dir_of

TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, hidden_dim=32, eval_frequency=150, eval_episodes=2, log_frequency=50,
            progress=False, cuda=False, torch_threads=1, save_eval_states=True,
            scale_bounded_obs=False)  # raw states: the saved ones are exact (sac_alh.py scales by default)


@pytest.mark.parametrize("variant", [dict(adaptive=True), dict(hypothesis=False)], ids=["alh-a", "plain"])
def test_each_evaluation_step_keeps_its_action_and_h_norm(script, tmp_path, variant):
    script.main(script.Args(**{**TINY, "runs_dir": str(tmp_path), **variant}))
    path = run_dir_of(tmp_path) / "eval_states.npz"
    with np.load(path) as saved:
        episodes = episode_states(saved)
        assert sorted(episodes) == [f"step{k}_episode{i}" for k in (150, 300) for i in (0, 1)]
        for key, states in episodes.items():
            actions = saved[f"{key}_actions"]
            assert actions.shape == (len(states) - 1, 1) and np.all(np.abs(actions) <= 6.0)
            # MultiNormEnv: s' = float32(s + a), observed clipped to [0, 600], so each saved action is the one that
            # made the next saved state
            moved = np.clip((states[:-1].astype(np.float64) + actions).astype(np.float32), 0.0, 600.0)
            np.testing.assert_array_equal(states[1:], moved)
            if variant.get("hypothesis", True):
                norms = saved[f"{key}_h_norms"]
                assert norms.shape == (len(actions),)
                # h' starts at h_0 and is a unit vector after every adaptive step
                np.testing.assert_allclose(norms[1:], 1.0, rtol=0, atol=1e-5)
            else:
                assert f"{key}_h_norms" not in saved.files
    # the case-study reader takes the states alone, or the actions
    states, actions = read_eval_states(path), read_eval_states(path, "actions")
    assert sorted(states) == sorted(actions) == [150, 300]
    assert len(states[300]) == len(actions[300]) + 2  # two episodes, each one state more than actions
