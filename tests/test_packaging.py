"""ndp-il and its LeRobot plugin install as two wheels, the plugin depending on ndp-il.

Both wheels are built from a copy of the sources and installed into a fresh virtual
environment, offline: the dependencies come from uv's cache of the locked versions (the ones
``make`` installed), the two projects from their wheels. lerobot's own programs then find the
plugin there (``lerobot-train --policy.type=ndp``), as in any lerobot 0.4 environment.
"""

import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # builds two wheels, makes an environment, runs lerobot-train

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = Path("ndp_il") / "lerobot" / "distribution"
NOT_BUILT = ("*.egg-info", "__pycache__", "build", ".venv", ".git", "datasets", "outputs",
             "tests", "docs", "notebooks", ".pytest_cache", ".ruff_cache")
ENV = dict(os.environ, UV_OFFLINE="1", HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1",
           MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
for name in ("VIRTUAL_ENV", "UV_PROJECT_ENVIRONMENT", "PYTHONPATH"):
    ENV.pop(name, None)  # nothing of this checkout's environment
ENV.pop("PYTHONDONTWRITEBYTECODE", None)  # the first import compiles, the next ones reuse it


def uv():
    """The uv that made the environment (tools/bootstrap_env.sh: a command, or pip's module)."""
    if found := shutil.which("uv"):
        return [found]
    python = shutil.which("python3")
    if python and subprocess.run([python, "-m", "uv", "--version"],
                                 capture_output=True).returncode == 0:
        return [python, "-m", "uv"]
    raise AssertionError("no uv found (tools/bootstrap_env.sh installs it)")


def run(*command, **options):
    options.setdefault("cwd", tempfile.gettempdir())  # `python -c` would import ./ndp_il
    done = subprocess.run([str(part) for part in command], env=options.pop("env", ENV),
                          capture_output=True, text=True, **options)
    assert done.returncode == 0, (command, done.stdout[-2000:], done.stderr[-3000:])
    return done


def requirements(wheel):
    with zipfile.ZipFile(wheel) as archive:
        name = next(n for n in archive.namelist() if n.endswith(".dist-info/METADATA"))
        lines = archive.read(name).decode().splitlines()
    return [line.split(":", 1)[1].strip() for line in lines if line.startswith("Requires-Dist:")]


@pytest.fixture(scope="module")
def wheels(tmp_path_factory):
    """The two wheels, built from a copy of the sources (a build writes into its source tree)."""
    work = tmp_path_factory.mktemp("packaging")
    source = work / "src"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(*NOT_BUILT))
    dist = work / "dist"
    run(*uv(), "build", "--wheel", "--out-dir", dist, source)
    run(*uv(), "build", "--wheel", "--out-dir", dist, source / PLUGIN)
    toolkit = next(dist.glob("ndp_il-*.whl"))
    plugin = next(dist.glob("lerobot_policy_ndp-*.whl"))
    return source, toolkit, plugin


def test_the_plugin_depends_on_ndp_il_and_ndp_il_not_on_the_plugin(wheels):
    _, toolkit, plugin = wheels
    assert requirements(plugin) == ["ndp-il==0.1.0"]
    toolkit_needs = requirements(toolkit)
    assert any(need.startswith("lerobot==") for need in toolkit_needs)
    assert not any(need.startswith("lerobot_policy_ndp") for need in toolkit_needs)
    with zipfile.ZipFile(toolkit) as archive:  # the toolkit's wheel leaves the plugin out
        names = archive.namelist()
    assert "ndp_il/lerobot/modeling_ndp.py" in names
    assert not any(name.startswith("lerobot_policy_ndp") for name in names)
    assert not any("distribution" in name for name in names)


def test_both_wheels_install_into_a_fresh_environment_where_lerobot_train_trains_ndp(
        wheels, foreign_reach, tmp_path):
    source, toolkit, plugin = wheels
    venv = tmp_path / "venv"
    # the locked dependencies only (neither project), from uv's cache: no network
    run(*uv(), "sync", "--frozen", "--no-install-workspace", "--no-dev", "--python",
        sys.executable, "--project", source,
        env=dict(ENV, UV_PROJECT_ENVIRONMENT=str(venv)))
    python = venv / "bin" / "python"
    assert run(python, "-c", "import importlib.util as u; print(u.find_spec('ndp_il'))"
               ).stdout.strip() == "None"  # nothing of ndp-il before its wheel
    run(*uv(), "pip", "install", "--python", python, "--no-deps", toolkit, plugin)
    check = subprocess.run([*uv(), "pip", "check", "--python", str(python)], env=ENV,
                           capture_output=True, text=True, cwd=tmp_path)
    # every declared requirement is met, but torchcodec, which uv's override leaves out
    # on purpose (pyproject.toml: it needs system FFmpeg libraries)
    problems = [line for line in check.stdout.splitlines() + check.stderr.splitlines()
                if "requires" in line]
    assert all("torchcodec" in line for line in problems), check.stdout + check.stderr

    # plain Python: lerobot's plugin discovery, then its policy factory; the installed wheel
    found = run(python, "-c", "from lerobot.utils.import_utils import "
                "register_third_party_plugins as r; r(); from lerobot.policies.factory "
                "import get_policy_class as g; import ndp_il; "
                "print(g('ndp').__module__, ndp_il.__file__)")
    module, imported_from = found.stdout.strip().splitlines()[-1].split()
    assert module == "ndp_il.lerobot.modeling_ndp"
    assert imported_from.startswith(str(venv))  # not this checkout
    out = tmp_path / "trained"
    trained = run(venv / "bin" / "lerobot-train", "--policy.type=ndp",
                  "--dataset.repo_id=local/reach", f"--dataset.root={foreign_reach}",
                  "--dataset.video_backend=pyav", "--policy.device=cpu",
                  "--policy.push_to_hub=false", "--steps=2", "--batch_size=4",
                  "--num_workers=0", "--save_freq=2", "--log_freq=1", f"--output_dir={out}",
                  "--wandb.enable=false", "--seed=0", cwd=tmp_path)
    assert "loss:" in trained.stderr
    saved = out / "checkpoints" / "last" / "pretrained_model" / "config.json"
    assert '"type": "ndp"' in saved.read_text()
