#!/usr/bin/env bash
# The main job: set up on first use, start the bus and every service, play one game, stop
# everything, and say where the outputs are. Options per ../shared/ARCHITECTURE.md; the sim,
# solver and bus options are peeled off for their services, and all go to the conductor.
#   deploy/run_all.sh                      robot vs robot, default engine settings
#   deploy/run_all.sh --white human        you play white (moves on standard input)
#   deploy/run_all.sh --serve              services only, until Ctrl-C
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash deploy/setup.sh >&2

bus_endpoint="tcp/127.0.0.1:7447"
out=""
resume=""
seed=0
realtime=0
engine=""
serve=0
robot=""
conductor_args=()
while [ $# -gt 0 ]; do
    case "$1" in
        --bus) bus_endpoint="$2"; shift 2 ;;
        --out) out="$2"; conductor_args+=(--out "$2"); shift 2 ;;
        --resume) resume="$2"; conductor_args+=(--resume "$2"); shift 2 ;;
        --seed) seed="$2"; conductor_args+=(--seed "$2"); shift 2 ;;
        --realtime) realtime="$2"; conductor_args+=(--realtime "$2"); shift 2 ;;
        --engine) engine="$2"; conductor_args+=(--engine "$2"); shift 2 ;;
        --serve) serve=1; shift ;;
        --robot) robot="$2"; shift 2 ;;
        -h|--help)
            sed -n '2,8p' "$0"; echo
            .venv/bin/python -m services.conductor --help
            exit 0 ;;
        *) conductor_args+=("$1"); shift ;;
    esac
done
if [ -n "$robot" ]; then
    echo "run_all: --robot (the hardware gateway) is not available yet; see issue 7" >&2
    exit 2
fi
if [ -z "$out" ] && [ -z "$resume" ]; then
    out="games/$(date +%Y%m%d-%H%M%S)"
    conductor_args+=(--out "$out")
fi
game_dir="${resume:-$out}"
mkdir -p "$game_dir/rrd"
game_dir="$(cd "$game_dir" && pwd)"
logs="$game_dir/logs"
mkdir -p "$logs"

export MUJOCO_GL="${MUJOCO_GL:-egl}"
export RERUN_ANALYTICS=0
export CHESSBOT_RERUN_DIR="$game_dir/rrd"
if [ -f "$game_dir/recording_id" ]; then
    CHESSBOT_RECORDING_ID="$(cat "$game_dir/recording_id")"
else
    CHESSBOT_RECORDING_ID="chessbot-$(date +%s)-$$"
    echo "$CHESSBOT_RECORDING_ID" > "$game_dir/recording_id"
fi
export CHESSBOT_RECORDING_ID

py=.venv/bin/python
pids=()
cleanup() {
    local status=$?
    trap - EXIT INT TERM
    for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
    for _ in $(seq 1 100); do
        alive=0
        for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
        [ "$alive" -eq 0 ] && break
        sleep 0.1
    done
    for pid in "${pids[@]}"; do kill -KILL "$pid" 2>/dev/null || true; done
    wait 2>/dev/null || true
    if ls "$game_dir"/rrd/*.rrd >/dev/null 2>&1; then
        .venv/bin/rerun rrd merge "$game_dir"/rrd/*.rrd -o "$game_dir/recording.rrd" \
            >"$logs/rrd-merge.log" 2>&1 || echo "run_all: merging the recording failed, see $logs/rrd-merge.log" >&2
    fi
    echo
    echo "game directory: $game_dir"
    [ -f "$game_dir/game.pgn" ] && echo "  game.pgn       $game_dir/game.pgn"
    [ -f "$game_dir/report.json" ] && echo "  report.json    $game_dir/report.json"
    [ -f "$game_dir/recording.rrd" ] && echo "  recording.rrd  $game_dir/recording.rrd   (replay: .venv/bin/rerun $game_dir/recording.rrd)"
    echo "  service logs   $logs/"
    exit "$status"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

start() {  # start NAME ARGS...: one service in the background, its output in logs/NAME.log
    local name="$1"; shift
    "$py" -m "services.$name" --bus "$bus_endpoint" "$@" >"$logs/$name.log" 2>&1 &
    pids+=($!)
}

"$py" -m services.router --listen "$bus_endpoint" >"$logs/router.log" 2>&1 &
pids+=($!)
start sim --seed "$seed" --realtime "$realtime"
start vision
start planner
start solver ${engine:+--engine "$engine"}

if [ "$serve" -eq 1 ]; then
    echo "run_all: services up on $bus_endpoint; Ctrl-C stops them"
    wait -n "${pids[@]}" || true
    echo "run_all: a service exited; stopping" >&2
    exit 1
fi

echo "run_all: playing; outputs in $game_dir" >&2
"$py" -m services.conductor --bus "$bus_endpoint" "${conductor_args[@]}"
