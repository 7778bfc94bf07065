"""Shared fixtures, and the suite's watchdog.

The watchdog turns a hung test into a failure instead of a CI run that never ends: after
``TEST_LIMIT_S`` a test gets an exception raised in its main thread (SIGALRM, as a signal
interrupts the waits a hang sits in: a pipe, a lock, a child), whose traceback says where it
hung; a test still running ``HARD_LIMIT_S`` later (stuck in C, or hung again in its clean-up)
has every thread's stack dumped to ``.pytest_watchdog/`` and its process ended, which pytest-xdist
reports as a crash of that test and replaces the worker. The limits are far above the slowest
test's time, so only a hang reaches them.
"""

import faulthandler
import os
import signal
from pathlib import Path

TEST_LIMIT_S = int(os.environ.get("NDP_IL_TEST_LIMIT_S", "900"))
HARD_LIMIT_S = int(os.environ.get("NDP_IL_TEST_HARD_LIMIT_S", "120"))
WATCHDOG_DIR = Path(__file__).resolve().parent.parent / ".pytest_watchdog"


class HungTestError(Exception):
    """A test ran past ``TEST_LIMIT_S``: a hang."""




def random_dmp_inputs(b, d, n, dtype=None, seed=0, weight_scale=50.0):
    import torch  # here, so that the watchdog's own tests start a bare pytest quickly

    dtype = torch.float64 if dtype is None else dtype
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(b, d, n, generator=gen, dtype=dtype) * weight_scale
    g = torch.randn(b, d, generator=gen, dtype=dtype)
    y0 = torch.randn(b, d, generator=gen, dtype=dtype)
    dy0 = torch.randn(b, d, generator=gen, dtype=dtype)
    return w, g, y0, dy0


import pytest  # noqa: E402


def wait_until(condition, timeout: float, what: str, process=None, interval: float = 0.2):
    """Poll ``condition()`` until it is true (returned), instead of sleeping a fixed time.

    Fails with a message naming ``what`` (the condition waited for) after ``timeout`` seconds,
    or at once, with its exit status and stderr, when ``process`` (a ``Popen``) ends first.
    """
    import time

    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if process is not None and process.poll() is not None:
            out, err = process.communicate()
            raise AssertionError(f"the process ended (exit status {process.returncode}) "
                                 f"before {what}: {err or out}")
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout} s waiting until {what}")
        time.sleep(interval)


def _over_limit(signum, frame):
    raise HungTestError(f"the test ran over {TEST_LIMIT_S} s (the suite's watchdog): a hang")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Arm the watchdog for the whole of one test (set-up, call and tear-down)."""
    if TEST_LIMIT_S <= 0 or not hasattr(signal, "SIGALRM"):
        yield
        return
    WATCHDOG_DIR.mkdir(exist_ok=True)
    dump = open(WATCHDOG_DIR / f"{os.getpid()}.txt", "w")  # noqa: SIM115 (kept open for the dump)
    dump.write(f"{item.nodeid}\n")
    dump.flush()
    previous = signal.signal(signal.SIGALRM, _over_limit)
    signal.setitimer(signal.ITIMER_REAL, TEST_LIMIT_S)
    faulthandler.dump_traceback_later(TEST_LIMIT_S + HARD_LIMIT_S, exit=True, file=dump)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        dump.close()
        os.unlink(dump.name)


@pytest.fixture(scope="session")
def tiny_digits(tmp_path_factory):
    """A 40-digit dataset (30 train / 10 test), written once per test session."""
    from ndp_il.data.digit_dataset import write_digit_dataset

    root = tmp_path_factory.mktemp("data") / "digits40"
    write_digit_dataset(root, num=40, seed=3, test_fraction=0.25, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_checkpoints(tiny_digits, tmp_path_factory):
    """One 2-epoch checkpoint per digit model, trained once per test session."""
    from ndp_il.training.loop import TrainConfig, train

    folder = tmp_path_factory.mktemp("checkpoints")
    config = TrainConfig(epochs=2, batch_size=10, eval_every=1)
    paths = {}
    for name in ("ndp", "cnn", "cnn-dmp"):
        paths[name] = folder / name
        train(name, tiny_digits, paths[name], config, progress=False)
    return paths


@pytest.fixture(scope="session")
def pick_demos(tmp_path_factory):
    """The tiny Pick dataset: six expert episodes (5 train, 1 validation), collected once per
    test session (copy it before changing it)."""
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert

    root = tmp_path_factory.mktemp("robot") / "pick6"
    collect("pick", root, 6, load_expert("pick").act, seed=0, progress=False)
    return root


@pytest.fixture
def small_filesystem(tmp_path):
    """``make(size_kb, read_only=False)`` -> a folder on a real tmpfs of that size, or None
    where this machine cannot mount one (tests then inject the same OS error instead)."""
    import os
    import subprocess

    mounted = []

    def make(size_kb: int, read_only: bool = False):
        folder = tmp_path / f"fs{len(mounted)}"
        folder.mkdir()
        options = f"size={size_kb}k" + (",ro" if read_only else "")
        if os.environ.get("NDP_IL_TEST_NO_MOUNT"):  # exercise the injected-error path
            return None
        try:
            result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs",
                                     str(folder)], capture_output=True)
        except OSError:  # no mount command
            return None
        if result.returncode != 0:
            return None
        mounted.append(folder)
        return folder

    yield make
    for folder in mounted:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def write_lerobot_dataset(root, episodes, *, fps=10, camera=None, task="reach the target",
                          action_names=None):
    """Write ``episodes`` (dicts of per-frame arrays) with lerobot's own LeRobotDataset writer.

    No ndp-il metadata: the dataset ndp-il did not write. Keys: ``state`` (n, S), optional
    ``environment`` (n, E), ``action`` (n, A; optional too), optional ``image``
    (n, H, W, 3) uint8 stored as the image feature ``observation.images.<camera>``.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    first = episodes[0]
    features = {"observation.state": {"dtype": "float32", "shape": (first["state"].shape[1],),
                                      "names": None}}
    if "action" in first:  # a recording without actions has none
        features["action"] = {"dtype": "float32", "shape": (first["action"].shape[1],),
                              "names": action_names}
    if "environment" in first:
        features["observation.environment_state"] = {
            "dtype": "float32", "shape": (first["environment"].shape[1],), "names": None}
    if camera is not None:
        features[f"observation.images.{camera}"] = {
            "dtype": "image", "shape": first["image"].shape[1:],
            "names": ["height", "width", "channels"]}
    dataset = LeRobotDataset.create("local/foreign", fps, features=features, root=root,
                                    use_videos=False, image_writer_threads=0)
    for episode in episodes:
        for t in range(len(episode["state"])):
            frame = {"observation.state": episode["state"][t], "task": task}
            if "action" in episode:
                frame["action"] = episode["action"][t]
            if "environment" in episode:
                frame["observation.environment_state"] = episode["environment"][t]
            if camera is not None:
                frame[f"observation.images.{camera}"] = episode["image"][t]
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return root


def reach_episodes(n_episodes, n_frames=30, seed=0, image_side=None):
    """A point reaching a goal: ``s`` its position, the goal is the environment state, and the
    action the next absolute position target ``p + 0.3 (g - p)`` (a smooth, learnable law)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_episodes):
        p, g = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        states, actions = [], []
        for _ in range(n_frames):
            target = p + 0.3 * (g - p)
            states.append(p.copy())
            actions.append(target)
            p = target
        episode = {"state": np.float32(states), "action": np.float32(actions),
                   "environment": np.float32(np.tile(g, (n_frames, 1)))}
        if image_side is not None:  # the goal drawn as a bright square
            image = np.zeros((n_frames, image_side, image_side, 3), dtype=np.uint8)
            x, y = ((g[:2] + 1) / 2 * (image_side - 4)).astype(int)
            image[:, y:y + 4, x:x + 4] = 255
            episode["image"] = image
        out.append(episode)
    return out


@pytest.fixture(scope="session")
def foreign_reach(tmp_path_factory):
    """A LeRobot dataset ndp-il did not write (lerobot's writer): 8 reach episodes of 30 frames,
    observation.state (3), observation.environment_state (3), absolute actions (3)."""
    root = tmp_path_factory.mktemp("foreign") / "reach"
    return write_lerobot_dataset(root, reach_episodes(8))


TRAINED_FIXTURES = {"tiny_checkpoints", "pick_checkpoints", "tiny_expert", "workspace"}
"""Fixtures that train a model or a PPO expert: a test using one is in the slow tier."""


def pytest_collection_modifyitems(config, items):
    """Mark every test that uses a trained fixture as slow (left out of `make test-fast`)."""
    for item in items:
        if TRAINED_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
