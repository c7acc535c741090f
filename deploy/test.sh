#!/usr/bin/env bash
# The test command: sets everything up on a fresh machine, then lint, types, tests.
# Extra arguments go to pytest (e.g. deploy/test.sh -k solver).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash deploy/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
echo "== ruff"
.venv/bin/ruff check .
echo "== ruff format"
.venv/bin/ruff format --check .
echo "== mypy"
.venv/bin/mypy
echo "== pytest"
.venv/bin/python -m pytest "$@"
