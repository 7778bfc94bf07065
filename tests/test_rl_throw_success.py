"""Throw's success fires in RL training: a throw into the bin counts, a failed one does not.

The authors' Throw never reported a success. Here the shipped PPO expert (success about 0.9)
acts through the env ``train_rl`` builds for an NDP run on Throw (VecNormalize(DummyVecEnv(
ChunkEnv)), the stale sub-step reward on), and the episode's flag goes through ``train_rl``'s
own callback, whose window gives ``metrics.csv``'s success rate; the task's own evaluation of
the same seeds (the one episode runner) says the same.
"""

import numpy as np
import pytest

from ndp_il.envs.runner import evaluate_policy
from ndp_il.experts import load_expert
from ndp_il.rl.chunk_env import episode_seed
from ndp_il.rl.settings import RLSettings
from ndp_il.rl.training import _callback, make_vec_env

SEED = 0


def zeros(s):
    return np.zeros(7, np.float32)


@pytest.mark.slow
def test_a_throw_into_the_bin_is_a_training_success_and_a_failed_throw_is_not(tmp_path):
    expert = load_expert("throw")
    settings = RLSettings(task="throw", algo="ndp", seed=SEED).resolved()
    assert settings.stale_reward and settings.k == 5
    venv = make_vec_env(settings)
    window = {"episodes": 0, "success": [], "return": [], "training": [], "wall_time_s": 0.0}
    callback = _callback(settings, tmp_path, window, False, None, 0.0, tmp_path)
    venv.reset()

    def run_episode(act):
        """One training episode of ``act`` on the live ``s``: ``info["episode"]``."""
        while True:
            live = venv.get_attr("live")[0]  # the policy's own s is the chunk start's
            _, _, dones, infos = venv.step(act(live)[None])
            callback.update_locals({"dones": dones, "infos": infos})
            callback._on_step()  # what SB3 calls after every step of a rollout
            if dones[0]:
                return infos[0]["episode"]

    played = [run_episode(expert.act)]
    while not played[-1]["s"] and len(played) < 5:
        played.append(run_episode(expert.act))
    thrown = len(played) - 1
    assert played[thrown]["s"] is True  # within 5 episodes of a 0.9 expert
    played.append(run_episode(zeros))
    assert played[-1]["s"] is False and played[-1]["l"] == 50
    recorded = callback.window_state()
    assert recorded["episodes"] == len(played)
    assert recorded["success"] == [float(p["s"]) for p in played]  # metrics' success window
    assert recorded["success"][thrown] == 1.0 and recorded["success"][-1] == 0.0
    for e, (act, flag) in enumerate([(expert.act, p["s"]) for p in played[:-1]]
                                    + [(zeros, False)]):
        own = evaluate_policy("throw", act, 1, episode_seed(SEED, 0, e))["per_episode"][0]
        assert own["success"] == flag
        assert own["return"] == pytest.approx(played[e]["r"], rel=1e-9)
    venv.close()
