#!/usr/bin/env bash
# The main job: set up on first use, start the bus and every service, play one game (or a
# match), stop everything, and say where the outputs are. The work is `chessbot run`
# (services/match); every option is in docs/ARCHITECTURE.md.
#   deploy/run_all.sh                      robot vs robot, default engine settings
#   deploy/run_all.sh --white human        you play white (moves on standard input)
#   deploy/run_all.sh --serve              services + the sim's UDP gateway on 8555, until Ctrl-C
#   deploy/run_all.sh --robot udp://H:P    no sim: the hardware gateway drives a UDP robot
#                                          (--dialect paper, --allow-remote, --local-host ADDR)
#   deploy/run_all.sh --clean-camera       sim images without sensor noise and lighting change
#   deploy/run_all.sh --engine-white /usr/games/toga2 --engine-black stockfish
#   deploy/run_all.sh --viewer             watch live in Rerun's viewer (needs a display)
#   deploy/run_all.sh --web [PORT]         watch live in a browser (default port 9090)
#   deploy/run_all.sh --boards 4 --replicas 2 --max-plies 40
#                                          a match: 4 boards sharing 2 replicas of vision,
#                                          planner and solver; --resume MATCHDIR continues it
#   deploy/run_all.sh --cell-file cell.toml  the cell from a file (--cell ID: the bus cell id)
# Paths are relative to the directory you run it from. A wrong option is one line and exit 2
# before anything starts; an existing game directory is refused unless continued with --resume.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
for arg in "$@"; do
    case "$arg" in
        -h|--help)
            # No set-up for help: the full list once installed, else this header.
            if [ -x "$root/.venv/bin/python" ] && [ -d "$root/services/match" ]; then
                exec "$root/.venv/bin/python" -m services.match --help
            fi
            awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
            echo "(run deploy/setup.sh, or any game, to install; then --help lists every option)"
            exit 0 ;;
    esac
done
bash "$root/deploy/setup.sh" >&2
exec "$root/.venv/bin/python" -m services.match "$@"
