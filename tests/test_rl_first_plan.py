"""The first plan of an episode reads reset()'s observation, not the last episode's."""

import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from ndp_il.envs.registry import make_env
from ndp_il.rl.chunk_env import ChunkEnv, episode_seed


def test_after_an_episode_ends_the_next_plan_reads_the_reset_observation():
    venv = DummyVecEnv([lambda: ChunkEnv("throw", k=5, stale_reward=True, seed=4,
                                         max_steps=7)])  # 7 steps: ends inside a chunk
    obs = venv.reset()
    first = obs["s"][0].copy()
    rng = np.random.default_rng(0)
    for step in range(7):
        obs, _, dones, infos = venv.step(rng.uniform(-1, 1, (1, 7)).astype(np.float32))
        assert dones[0] == (step == 6)
    terminal = infos[0]["terminal_observation"]
    assert terminal["substep"].argmax() == 2  # the old episode ended at sub-step 2
    fresh_env = make_env("throw", max_steps=7)
    reset_obs, _ = fresh_env.reset(seed=episode_seed(4, 0, 1))  # episode 1's own reset
    np.testing.assert_array_equal(obs["s"][0], reset_obs)
    np.testing.assert_array_equal(obs["start_state"][0], reset_obs)
    assert obs["substep"][0].argmax() == 0 and obs["substep"][0].sum() == 1
    np.testing.assert_array_equal(obs["previous_action"][0], np.zeros(7))  # the rest action
    assert not np.array_equal(obs["s"][0], terminal["s"])
    assert obs["s"][0][31] == 0.0 and not np.array_equal(obs["s"][0], first)  # a new episode
    venv.close()


def test_the_policy_plans_the_first_chunk_from_the_reset_state():
    from ndp_il.rl.settings import RLSettings
    from ndp_il.rl.training import make_vec_env, new_model

    settings = RLSettings(task="throw", algo="ndp", steps=8, n_steps=8, batch_size=4).resolved()
    venv = make_vec_env(settings, env_kwargs={"max_steps": 3})
    policy = new_model(settings, venv).policy
    obs = venv.reset()
    for _ in range(3):
        obs, _, dones, infos = venv.step(np.zeros((1, 7), np.float32))
    assert dones[0]
    as_tensor = {key: torch.as_tensor(value) for key, value in obs.items()}
    with torch.no_grad():
        means = policy.sub_step_means(as_tensor)
    raw = venv.get_original_obs()["start_state"]
    arm = raw[0, 18:24] / 0.2  # Throw's y: the servo targets in action units, at reset: home
    np.testing.assert_allclose(arm, make_env("throw").reset(seed=0)[0][18:24] / 0.2)
    assert torch.isfinite(means).all() and means.shape == (1, 5, 7)
    venv.close()
