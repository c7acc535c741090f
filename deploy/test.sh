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
# Two workers, one test file each at a time: most of the suite's time is real processes waiting
# on each other (lossy UDP, deadlines, a browser), so two files at once roughly halve it on two
# cores. CHESSBOT_TEST_WORKERS=0 runs it in one process.
.venv/bin/python -m pytest -n "${CHESSBOT_TEST_WORKERS:-2}" --dist loadfile "$@"
