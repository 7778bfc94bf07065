"""Within a chunk the reward reads the chunk-start world (the live one with fresh_reward)."""

import numpy as np
import pytest

from ndp_il.envs.registry import scripted_teacher, task_spec
from ndp_il.rl.chunk_env import ChunkEnv


def metaworld_reward_with_world(env, world_of, action):
    """Meta-World's reward now (the live hand, pads) with the objects and goal of ``world_of``."""
    if task_spec(env.task).family != "metaworld":
        return None
    world = list(task_spec(env.task).environment_index)
    mixed = env.live.astype(np.float64)
    mixed[world] = world_of[world]
    return env.env.unwrapped.evaluate_state(mixed, action)[0]


def scripted_chunks(task, stale, steps):
    """Run the task's scripted controller through a ChunkEnv; per step (j, s_c, s, r, r_task)."""
    env = ChunkEnv(task, k=5, stale_reward=stale, seed=1)
    obs, _ = env.reset()
    teacher = scripted_teacher(task)
    rows = []
    for _ in range(steps):
        j, chunk_start = int(obs["substep"].argmax()), obs["start_state"]
        action = teacher(env.env, env.live)
        before = env.task_return
        obs, reward, _, _, _ = env.step(action)
        rows.append((j, chunk_start, env.live.copy(), reward, env.task_return - before,
                     metaworld_reward_with_world(env, chunk_start, action)))
    env.close()
    return rows, env


def test_push_sub_step_reward_reads_the_chunk_start_puck_and_the_live_hand():
    rows, env = scripted_chunks("push", stale=True, steps=120)
    moved = [r for r in rows if not np.allclose(r[1][4:7], r[2][4:7], atol=1e-4)]
    assert len(moved) > 10  # the scripted push moved the puck inside chunks
    for _, _, _, reward, _, with_chunk_start_world in rows:
        assert reward == pytest.approx(with_chunk_start_world, abs=1e-9)
    # the stale reward differs from the task's own where the puck moved within the chunk
    assert any(abs(r[3] - r[4]) > 1e-6 for r in moved)
    fresh, _ = scripted_chunks("push", stale=False, steps=120)  # fresh_reward: the live world
    assert all(r[3] == pytest.approx(r[4], abs=1e-9) for r in fresh)
    assert [r[3] for r in fresh] != [r[3] for r in rows]


def test_throw_sub_step_rewards_are_the_chunk_start_state_reward():
    """Throw's reward reads the world only: all k sub-steps get the chunk start's reward."""
    rows, _ = scripted_chunks("throw", stale=True, steps=50)
    chunks = [rows[i:i + 5] for i in range(0, 50, 5)]
    for previous, chunk in zip(chunks, chunks[1:], strict=False):
        assert [r[0] for r in chunk] == [0, 1, 2, 3, 4]
        # the chunk starts where the previous chunk's last step ended: its task reward
        assert all(r[3] == pytest.approx(previous[-1][4], abs=1e-4) for r in chunk)
    assert len({round(r[4], 3) for r in rows}) > 5  # the cube flew: the task reward changed
    fresh, _ = scripted_chunks("throw", stale=False, steps=50)
    assert all(r[3] == pytest.approx(r[4], abs=1e-9) for r in fresh)  # the task's own reward


def test_pick_stale_reward_reads_the_chunk_start_cube_and_live_fingers():
    rows, env = scripted_chunks("pick", stale=True, steps=50)
    for _, start, live, reward, _, _ in rows:
        near = np.linalg.norm(start[28:31] - live[25:28]) < 0.15
        assert reward == pytest.approx(float(start[30]) if near else 0.0, abs=1e-6)
    assert any(r[3] > 0 for r in rows)  # the scripted pick lifted the cube near the fingers
