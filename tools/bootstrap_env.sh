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
"${UV[@]}" sync --locked --extra dev --python 3.11
touch .venv/.ndp-il-installed
