#!/usr/bin/env bash
# One-time (and idempotent) set-up: Debian packages, a .venv, the project and its tools.
# Fast when already done: a stamp file records the pyproject.toml it installed.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

need_apt=()
[ -x /usr/games/stockfish ] || command -v stockfish >/dev/null 2>&1 || need_apt+=(stockfish)
# A second UCI engine (Toga II, a Fruit descendant without Stockfish's options) and a second PGN
# reader: the tests play against it and check game.pgn with a tool other than python-chess.
[ -x /usr/games/toga2 ] || need_apt+=(toga2)
[ -x /usr/games/pgn-extract ] || command -v pgn-extract >/dev/null 2>&1 || need_apt+=(pgn-extract)
# The two-host test builds network namespaces (ip, ss); process tests look for leftovers (pgrep).
{ command -v ip && command -v ss; } >/dev/null 2>&1 || need_apt+=(iproute2)
command -v pgrep >/dev/null 2>&1 || need_apt+=(procps)
# The browser tests (tests/test_web_viewer.py: the live Rerun web viewer; tests/test_webplay_browser.py:
# the player's page) drive Debian's headless chromium through Playwright, whose own browser
# download is not reachable here; only the tests use it.
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
for pkg in libegl1 libopengl0 libgl1-mesa-dri; do
    dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "setup: installing Debian packages: ${need_apt[*]}"
    sudo_cmd=()
    [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

python_bin="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $("$python_bin" --version)"
    "$python_bin" -m venv .venv
fi
stamp=.venv/.chessbot-installed
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "setup: installing Python packages into .venv"
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[dev]"
    echo "$want" > "$stamp"
fi
# Rerun's CLI sends usage analytics on first run; this project never phones home.
.venv/bin/rerun analytics disable >/dev/null 2>&1 || true
