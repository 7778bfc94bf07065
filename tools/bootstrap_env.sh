#!/usr/bin/env bash
# Create (or bring up to date) the project's virtual environment in .venv from uv.lock.
# Installs uv first when the machine has none. Used by `make demo` and `make test`.
set -euo pipefail
cd "$(dirname "$0")/.."

if command -v uv >/dev/null 2>&1; then
  UV=(uv)
elif python3 -m uv --version >/dev/null 2>&1; then
  UV=(python3 -m uv)
else
  echo "bootstrap: installing uv with pip" >&2
  python3 -m pip install --quiet uv \
    || python3 -m pip install --quiet --user --break-system-packages uv
  UV=(python3 -m uv)
fi

# --locked: install exactly the versions in uv.lock and fail if the lock is stale.
# --all-packages: the workspace member too, the LeRobot plugin (it depends on ndp-il).
# --compile-bytecode: every fresh interpreter (a CLI step, a test subprocess, the fork server
# of ndp_il/core/children.py) then imports torch and lerobot without compiling them anew,
# also where PYTHONDONTWRITEBYTECODE keeps Python from caching what it compiles.
"${UV[@]}" sync --locked --all-packages --extra dev --python 3.11 --compile-bytecode

# A command-line ffmpeg for viewing or converting the AV1 videos (README), with no system
# FFmpeg: imageio-ffmpeg (a dependency of imageio and robomimic) ships a static build.
if ffmpeg_exe=$(.venv/bin/python -c "import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())" \
                2>/dev/null); then
  ln -sf "$ffmpeg_exe" .venv/bin/ffmpeg
else
  echo "bootstrap: no ffmpeg from imageio-ffmpeg on this platform; .venv/bin/ffmpeg not made" >&2
fi
touch .venv/.ndp-il-installed
