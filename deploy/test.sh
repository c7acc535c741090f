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
# Three workers, one test file each at a time: most of the suite's time is real processes
# waiting on each other (lossy UDP, deadlines, a browser), so on two cores a third file beside
# two keeps them busy (872 tests: 11 min 25 s against 13 min 58 s with two, back to back).
# CHESSBOT_TEST_WORKERS=0 runs it in one process.
.venv/bin/python -m pytest -n "${CHESSBOT_TEST_WORKERS:-3}" --dist loadfile "$@"
