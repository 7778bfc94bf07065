"""Every algorithm trains Push on a fresh seeded goal every episode, the same ones for a seed.

The authors' code trained NDP and PPO-multi on one fixed Push goal and PPO on random ones.
Here ``train_rl`` itself runs (its own VecNormalize(DummyVecEnv(ChunkEnv)), SB3's seeding of
it, its auto-resets); every reset of the wrapper is recorded with the goal the policy reads,
``s``'s goal entries (named ``goal_x/y/z`` in the task's observation names).
"""

import numpy as np
import pytest

from ndp_il.envs.registry import make_env, task_spec
from ndp_il.rl.chunk_env import ChunkEnv, episode_seed
from ndp_il.rl.settings import ALGOS
from ndp_il.rl.training import train_rl

SEED, MAX_STEPS, STEPS = 3, 10, 64  # 64 control steps of 10-step episodes: 7 resets
TINY = {"n_steps": 32, "batch_size": 16, "n_epochs": 1, "eval_every": 0}
GOAL = [task_spec("push").observation_names.index(f"goal_{axis}") for axis in "xyz"]


@pytest.fixture(scope="module")
def resets(tmp_path_factory):
    """Per algorithm, every training reset: ``(rank, episode, goal in s, simulated goal)``."""
    recorded: dict[str, list] = {algo: [] for algo in ALGOS}
    running = []
    original = ChunkEnv.reset

    def recording_reset(self, **kwargs):
        obs, info = original(self, **kwargs)
        recorded[running[-1]].append((self.rank, self.episode, obs["start_state"][GOAL].copy(),
                                      np.asarray(self.env.unwrapped._target_pos)))
        return obs, info

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ChunkEnv, "reset", recording_reset)
        for algo in ALGOS:
            running.append(algo)
            train_rl("push", algo, STEPS, SEED, tmp_path_factory.mktemp(algo) / "run",
                     progress=False, env_kwargs={"max_steps": MAX_STEPS}, **TINY)
    return recorded


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_every_training_episode_resets_with_a_fresh_seeded_goal(resets, algo):
    episodes = resets[algo]
    assert [(rank, e) for rank, e, *_ in episodes] == [(0, e) for e in range(7)]
    goals = np.array([goal for *_, goal, _ in episodes])
    for *_, goal, simulated in episodes:  # s's goal entries are the simulation's goal
        np.testing.assert_allclose(goal, simulated, atol=1e-6)
    gaps = np.linalg.norm(goals[:, None, :2] - goals[None, :, :2], axis=-1)
    assert gaps[np.triu_indices(len(goals), 1)].min() > 1e-3  # every episode its own goal
    fresh = make_env("push", max_steps=MAX_STEPS)
    for _, e, goal, _ in episodes:  # episode e's goal is that of its seed (SEED, rank 0, e)
        np.testing.assert_array_equal(goal, fresh.reset(seed=episode_seed(SEED, 0, e))[0][GOAL])
    fresh.close()


@pytest.mark.slow
def test_the_three_algorithms_train_on_the_same_goals_for_a_seed(resets):
    ndp = [(e, goal.tolist()) for _, e, goal, _ in resets["ndp"]]
    for algo in ("ppo-multi", "ppo"):
        assert [(e, goal.tolist()) for _, e, goal, _ in resets[algo]] == ndp
