import numpy as np
import pytest
from conftest import wait_until

from ndp_il.core.errors import NdpError
from ndp_il.envs.runner import LoadedPolicy, RunOptions, ScriptedSource, run_episodes


@pytest.mark.slow
def test_any_worker_count_gives_the_same_results_in_seed_order():
    seeds = [7, 5, 6]
    serial = run_episodes(ScriptedSource("pick"), seeds, workers=1)
    parallel = run_episodes(ScriptedSource("pick"), seeds, workers=2)
    assert [r["seed"] for r in serial] == seeds
    assert serial == parallel
    assert all(r["success"] for r in serial)  # the scripted pick lifts every cube
    assert {r["steps"] for r in serial} == {50}


@pytest.mark.slow
def test_the_policy_is_reset_before_every_episode():
    resets = []
    zero = np.zeros(7, dtype=np.float32)
    results = run_episodes(LoadedPolicy("pick", lambda s: zero, lambda: resets.append(1)),
                           [1, 2])
    assert len(resets) == 2 and [r["seed"] for r in results] == [1, 2]
    assert all(r["steps"] == 50 and not r["success"] for r in results)  # never lifts


@pytest.mark.slow
def test_the_run_options_reach_every_episode():
    early = run_episodes(ScriptedSource("push"), [3], options=RunOptions(stop_after_success=0))
    full = run_episodes(ScriptedSource("push"), [3])
    assert early[0]["success"] and full[0]["success"]
    assert early[0]["steps"] < full[0]["steps"] == 500  # ended at the first success


@pytest.mark.slow
def test_a_worker_s_error_reaches_the_caller_as_one_line():
    nan = np.full(7, np.nan, dtype=np.float32)
    with pytest.raises(NdpError, match="non-finite action at step 0"):
        run_episodes(LoadedPolicy("pick", lambda s: nan), [1, 2], workers=2)


def test_no_seeds_is_refused():
    with pytest.raises(NdpError, match="no episodes to run"):
        run_episodes(ScriptedSource("pick"), [])


@pytest.mark.slow
def test_expert_evaluation_runs_through_the_runner_on_any_worker_count():
    from ndp_il.experts import evaluate_expert, load_expert

    expert = load_expert("pick")
    one = evaluate_expert(expert, "pick", episodes=3, seed=20_000)
    two = evaluate_expert(expert, "pick", episodes=3, seed=20_000, workers=2)
    assert one == two and one["episodes"] == 3
    assert [e["seed"] for e in one["per_episode"]] == [20_000, 20_001, 20_002]


@pytest.mark.slow
def test_a_worker_that_dies_is_an_error_not_a_hang():
    import os

    calls = [0]

    def dies_in_its_third_step(s):
        calls[0] += 1
        if calls[0] == 3:
            os._exit(7)  # a segfault or an out-of-memory kill, as the parent sees it
        return np.zeros(7, np.float32)

    with pytest.raises(NdpError, match=r"^episode worker [12]/2 \(pid \d+\) ended \(exit code 7\) "
                                       r"while running the episode of seed [0-3]$"):
        run_episodes(LoadedPolicy("pick", dies_in_its_third_step), [0, 1, 2, 3], workers=2,
                     options=RunOptions(max_steps=5))


@pytest.mark.slow
def test_a_stream_closed_early_stops_its_workers_with_episodes_in_flight():
    import multiprocessing

    from ndp_il.envs.runner import Recording, record_episodes

    stream = record_episodes(ScriptedSource("pick"), range(100), workers=2, lookahead=4,
                             recording=Recording(sim_state=True))
    first = next(stream)
    assert first.seed == 0 and len(first.sim_states) == len(first.states) > 0
    stream.close()  # four episodes were in flight
    assert multiprocessing.active_children() == []


def _replies_then_dies(job: int) -> int:
    import os
    import threading

    threading.Timer(0.05, os._exit, args=(9,)).start()  # gone before the next job is sent
    return job


@pytest.mark.slow
def test_a_worker_that_dies_between_episodes_is_an_error_at_the_next_send():
    from ndp_il.envs.runner import _WorkerPool

    def jobs():
        yield 1
        # the worker's timer has fired: it has ended, so its end of the pipe is closed
        wait_until(lambda: not pool.workers[0].process.is_alive(), 30,
                   "the episode worker ended on its timer")
        yield 2

    with _WorkerPool(_replies_then_dies, ScriptedSource("pick"), RunOptions(), workers=1) as pool:
        results = pool.ordered(jobs(), window=1)
        assert next(results) == 1
        with pytest.raises(NdpError, match=r"^episode worker 1/1 \(pid \d+\) ended \(exit code 9\) "
                                           r"while waiting for its next episode$"):
            next(results)
