#!/usr/bin/env bash
# The main job: set up on first use, start the bus and every service, play one game, stop
# everything, and say where the outputs are. Options per docs/ARCHITECTURE.md; the sim,
# solver and bus options are peeled off for their services, and all go to the conductor.
#   deploy/run_all.sh                      robot vs robot, default engine settings
#   deploy/run_all.sh --white human        you play white (moves on standard input)
#   deploy/run_all.sh --serve              services + the sim's UDP gateway on 8555, until Ctrl-C
#   deploy/run_all.sh --robot udp://H:P    no sim: the hardware gateway drives a UDP robot
#       udp://H:P?dialect=paper (or --dialect paper): a robot that knows only Table 3; the
#       default dialect is tagged (<seq># tags + timed plans, docs/PROTOCOL.md)
#       --allow-remote: the robot may be off loopback; --local-host ADDR: the local address
#       the gateway sends from (default 127.0.0.1; for a remote robot, this host's address)
#   deploy/run_all.sh --serve --dialect paper   the UDP gateway answers Table 3 only
#   (env CHESSBOT_GATEWAY_ARGS: extra hardware-gateway options, e.g. "--resend-s 0.05")
#   deploy/run_all.sh --clean-camera       sim images without sensor noise and lighting change
#   deploy/run_all.sh --engine-white /usr/games/toga2 --engine-black stockfish
#   deploy/run_all.sh --viewer             watch live in Rerun's viewer (needs a display)
#   deploy/run_all.sh --web [PORT]         watch live in a browser: Rerun's web viewer on
#                                          127.0.0.1:PORT (default 9090); the URL is printed
#   --record-motion-hz N, --record-camera-hz N, --record-batch-s S   recording detail and
#                                          size (docs/RECORDING.md)
#   deploy/run_all.sh --boards 4 --replicas 2 --max-plies 40
#                                          a match: 4 boards at once sharing 2 replicas of
#                                          vision, planner and solver (services/match)
# Paths are relative to the directory you run it from. Every option: docs/ARCHITECTURE.md.
# A wrong option is one line and exit 2 before anything starts; an existing game directory is
# refused unless continued with --resume.
set -euo pipefail
caller="$PWD"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

die() { echo "run_all: $*" >&2; exit 2; }
# An option's path as the caller meant it: relative to the caller's directory.
from_caller() { case "$1" in /*) printf '%s' "$1" ;; *) printf '%s' "$caller/$1" ;; esac; }
# An engine is a path, or a name looked up on PATH and in /usr/games (Debian's engines).
engine_path() {
    case "$1" in
        */*) from_caller "$1" ;;
        *) if [ -e "$caller/$1" ]; then from_caller "$1"
           else PATH="$PATH:/usr/games" command -v "$1" || die "engine $1: not found on PATH or in /usr/games"; fi ;;
    esac
}
need_value() { [ $# -ge 2 ] && [ -n "$2" ] || die "$1 needs a value"; }

bus_endpoint="tcp/127.0.0.1:7447"
out=""
resume=""
seed=0
realtime=0
engine=""
engine_white=""
engine_black=""
serve=0
robot=""
dialect=""
allow_remote=0
local_host=127.0.0.1
sim_camera=""
viewer=0
web_port=""
boards=""
replicas=""
conductor_args=()
while [ $# -gt 0 ]; do
    case "$1" in
        --bus|--out|--resume|--seed|--realtime|--engine|--engine-white|--engine-black|--robot|--pgn-in|--zenoh-config|--dialect|--local-host|--record-motion-hz|--record-camera-hz|--record-batch-s|--boards|--replicas)
            need_value "$@" ;;
    esac
    case "$1" in
        --bus) bus_endpoint="$2"; shift 2 ;;
        --out) out="$(from_caller "$2")"; conductor_args+=(--out "$out"); shift 2 ;;
        --resume) resume="$(from_caller "$2")"; conductor_args+=(--resume "$resume"); shift 2 ;;
        --seed) seed="$2"; conductor_args+=(--seed "$2"); shift 2 ;;
        --realtime) realtime="$2"; conductor_args+=(--realtime "$2"); shift 2 ;;
        --engine) engine="$(engine_path "$2")"; conductor_args+=(--engine "$engine"); shift 2 ;;
        --engine-white) engine_white="$(engine_path "$2")"; conductor_args+=(--engine-white "$engine_white"); shift 2 ;;
        --engine-black) engine_black="$(engine_path "$2")"; conductor_args+=(--engine-black "$engine_black"); shift 2 ;;
        --pgn-in|--zenoh-config) conductor_args+=("$1" "$(from_caller "$2")"); shift 2 ;;
        --serve) serve=1; shift ;;
        --robot) robot="$2"; conductor_args+=(--robot-url "$2"); shift 2 ;;
        --dialect) dialect="$2"; shift 2 ;;
        --allow-remote) allow_remote=1; shift ;;
        --local-host) local_host="$2"; shift 2 ;;
        --clean-camera) sim_camera=" --noise-std 0 --lighting-jitter 0"; shift ;;
        --robot) robot="$2"; shift 2 ;;
        --viewer) viewer=1; shift ;;
        --web)
            if [[ "${2:-}" =~ ^[0-9]+$ ]]; then web_port="$2"; shift 2; else web_port=9090; shift; fi ;;
        --record-motion-hz) export CHESSBOT_RECORD_MOTION_HZ="$2"; shift 2 ;;
        --record-camera-hz) export CHESSBOT_RECORD_CAMERA_HZ="$2"; shift 2 ;;
        --record-batch-s) export RERUN_FLUSH_TICK_SECS="$2"; shift 2 ;;
        --boards) boards="$2"; shift 2 ;;
        --replicas) replicas="$2"; shift 2 ;;
        -h|--help)
            # No set-up for help: the header, then the conductor's options when installed.
            awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; echo
            if [ -x .venv/bin/python ]; then
                .venv/bin/python -m services.conductor --help
            else
                echo "(run deploy/setup.sh, or any game, to install; then --help lists every option)"
            fi
            exit 0 ;;
        *) conductor_args+=("$1"); shift ;;
    esac
done
# A match (--boards N > 1, or --replicas): services/match plays it; what it cannot do is refused.
match=0
if [ -n "$replicas" ] || { [ -n "$boards" ] && [ "$boards" != 1 ]; }; then
    match=1
    [ "$serve" -eq 0 ] || die "--serve plays nothing: it does not go with --boards or --replicas"
    [ -z "$robot" ] || die "--robot drives one robot: a match's boards are sims"
    [ -z "$resume" ] || die "--resume continues one game: resume a match's board with --resume <match dir>/board<i>, without --boards"
    [ "$viewer" -eq 0 ] && [ -z "$web_port" ] || die "--viewer and --web watch one game: open a board's recording.rrd (or its live sink) instead"
    [ -z "$dialect" ] && [ "$allow_remote" -eq 0 ] && [ "$local_host" = 127.0.0.1 ] \
        || die "--dialect, --allow-remote and --local-host are for --robot, which a match does not take"
fi
if [ -n "$robot" ] && [ "$serve" -eq 1 ]; then
    echo "run_all: --robot and --serve exclude each other (--serve is the robot side)" >&2
    exit 2
fi
case "$robot" in
    ""|udp://*:*) ;;
    *) echo "run_all: --robot $robot: want udp://HOST:PORT[?dialect=paper|tagged]" >&2; exit 2 ;;
esac
if [ -n "$resume" ]; then
    [ -z "$out" ] || [ "$out" = "$resume" ] || die "--out and --resume name different directories"
    [ -d "$resume" ] || die "--resume $resume: no such directory"
    [ -f "$resume/state.json" ] || die "--resume $resume: no state.json there, nothing to resume"
elif [ -n "$out" ] && [ -e "$out" ] && [ -n "$(ls -A "$out" 2>/dev/null || echo x)" ]; then
    die "--out $out already exists: continue that game with --resume $out, or choose another directory"
fi
bash deploy/setup.sh >&2
# Every conductor option that can be checked, before any service starts (one line, exit 2).
.venv/bin/python -m services.conductor --check --bus "$bus_endpoint" "${conductor_args[@]}" || exit 2
case "$dialect" in
    ""|paper|tagged) ;;
    *) echo "run_all: --dialect $dialect: want paper or tagged" >&2; exit 2 ;;
esac
if [ -n "$robot" ]; then
    # Checked here, before anything starts: the address, the dialect, loopback or --allow-remote.
    remote_flag=""
    if [ "$allow_remote" -eq 1 ]; then remote_flag="--allow-remote"; fi
    .venv/bin/python -m services.gateway.check "$robot" --dialect "$dialect" \
        --local-host "$local_host" $remote_flag || exit 2
fi
if [ -z "$out" ] && [ -z "$resume" ]; then
    # Date-time and this shell's pid: runs started in the same second get their own directory.
    out="$root/games/$(date +%Y%m%d-%H%M%S)-$$"
    conductor_args+=(--out "$out")
fi
if [ "$match" -eq 1 ]; then
    # The match directory is --out; services/match checks the rest (one line, exit 2) and plays.
    export MUJOCO_GL="${MUJOCO_GL:-egl}" RERUN_ANALYTICS=0
    exec .venv/bin/python -m services.match --boards "${boards:-1}" --replicas "${replicas:-1}" \
        --bus "$bus_endpoint" ${sim_camera:+--clean-camera} -- "${conductor_args[@]}"
fi
game_dir="${resume:-$out}"
mkdir -p "$game_dir"
game_dir="$(cd "$game_dir" && pwd)"
logs="$game_dir/logs"
mkdir -p "$logs"
# The supervisor's restarts are faults of the run: the conductor lists them in report.json.
conductor_args+=(--restarts-log "$logs/restarts.jsonl")

export MUJOCO_GL="${MUJOCO_GL:-egl}"
export RERUN_ANALYTICS=0
# One recording sink per run, on a free loopback port: every service streams to it, it writes
# recording.rrd as the game goes, and viewers (--viewer, --web) connect to it.
sink_port="$(.venv/bin/python -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
export CHESSBOT_RERUN_URL="rerun+http://127.0.0.1:$sink_port/proxy"
if [ -f "$game_dir/recording_id" ]; then
    CHESSBOT_RECORDING_ID="$(cat "$game_dir/recording_id")"
else
    CHESSBOT_RECORDING_ID="chessbot-$(date +%s)-$$"
    echo "$CHESSBOT_RECORDING_ID" > "$game_dir/recording_id"
fi
export CHESSBOT_RECORDING_ID

py=.venv/bin/python
supervisor_pid=""
viewer_pid=""
cleanup() {
    local status=$?
    trap - EXIT INT TERM
    if [ -n "$supervisor_pid" ]; then
        kill -TERM "$supervisor_pid" 2>/dev/null || true
        wait "$supervisor_pid" 2>/dev/null || true
    fi
    echo
    echo "game directory: $game_dir"
    [ -f "$game_dir/game.pgn" ] && echo "  game.pgn       $game_dir/game.pgn"
    [ -f "$game_dir/report.json" ] && echo "  report.json    $game_dir/report.json"
    for rrd in "$game_dir"/recording*.rrd; do
        [ -f "$rrd" ] && echo "  $(basename "$rrd")  $rrd   (open: .venv/bin/rerun $rrd)"
    done
    [ -n "$viewer_pid" ] && echo "  the viewer stays open with the whole game until you close it"
    echo "  service logs   $logs/"
    exit "$status"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# Every service runs under the supervisor, which restarts one that dies.
services=(
    "recorder|-m services.recorder sink --port $sink_port --save $(printf %q "$game_dir/recording.rrd")"
    "router|-m services.router --listen $bus_endpoint"
    "sim|-m services.sim --bus $bus_endpoint --seed $seed --realtime $realtime$sim_camera"
    "vision|-m services.vision --bus $bus_endpoint"
    "planner|-m services.planner --bus $bus_endpoint"
    "solver|-m services.solver --bus $bus_endpoint${engine:+ --engine $(printf %q "$engine")}${engine_white:+ --engine-white $(printf %q "$engine_white")}${engine_black:+ --engine-black $(printf %q "$engine_black")}"
)
if [ -n "$robot" ]; then
    # No sim: the hardware gateway takes its place on the bus and drives the UDP robot.
    services[2]="gateway-hardware|-m services.gateway --bus $bus_endpoint hardware --robot $(printf %q "$robot") --local-host $(printf %q "$local_host") --local-port ${CHESSBOT_GATEWAY_LOCAL_PORT:-8556}${dialect:+ --dialect $dialect}${CHESSBOT_GATEWAY_ARGS:+ $CHESSBOT_GATEWAY_ARGS}"
    if [ "$allow_remote" -eq 1 ]; then services[2]+=" --allow-remote"; fi
fi
if [ -n "$web_port" ]; then
    services+=("recorder-web|-m services.recorder web --port $web_port --sink $sink_port")
fi
if [ "$serve" -eq 1 ]; then
    # The sim's inbound UDP gateway, for a UDP controller (the paper's, or another run's --robot).
    services+=("gateway-inbound|-m services.gateway --bus $bus_endpoint inbound --udp-listen ${CHESSBOT_GATEWAY_LISTEN:-127.0.0.1:8555}${dialect:+ --dialect $dialect}")
    if [ "$allow_remote" -eq 1 ]; then services[-1]+=" --allow-remote"; fi
fi
"$py" - "$logs" "$py" "${services[@]}" > "$logs/supervisor.json" <<'PY'
import json, shlex, sys
logs, py, *entries = sys.argv[1:]
services = []
for entry in entries:
    name, args = entry.split("|", 1)
    services.append({"name": name, "argv": [py, *shlex.split(args)], "log": f"{logs}/{name}.log",
                     "stop_last": name == "recorder"})
print(json.dumps({"services": services, "max_restarts": 5}, indent=1))
PY
"$py" -m services.supervisor --spec "$logs/supervisor.json" >"$logs/supervisor.log" 2>&1 &
supervisor_pid=$!
echo "run_all: recording to $game_dir/recording.rrd; live stream $CHESSBOT_RERUN_URL" >&2
if [ -n "$web_port" ]; then
    echo "run_all: watch live at http://127.0.0.1:$web_port/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A$sink_port%2Fproxy" >&2
fi
if [ "$viewer" -eq 1 ]; then
    "$py" -m services.recorder viewer --sink "$sink_port" >"$logs/viewer.log" 2>&1 &
    viewer_pid=$!
fi

if [ "$serve" -eq 1 ]; then
    echo "run_all: services up on $bus_endpoint; Ctrl-C stops them"
    set +e
    wait "$supervisor_pid"  # non-zero when the supervisor gave up on a service
    code=$?
    set -e
    supervisor_pid=""
    exit "$code"
fi

echo "run_all: playing; outputs in $game_dir" >&2
# A conductor killed by a signal (crash, OOM, kill -9) is resumed from the game directory.
for attempt in 1 2 3 4 5 6; do
    set +e
    "$py" -m services.conductor --bus "$bus_endpoint" "${conductor_args[@]}"
    code=$?
    set -e
    if [ "$code" -le 128 ] || [ "$code" -eq 130 ] || [ "$attempt" -eq 6 ] \
        || [ ! -f "$game_dir/state.json" ]; then
        exit "$code"
    fi
    echo "run_all: the conductor died (exit $code); resuming from $game_dir" >&2
    conductor_args=(--resume "$game_dir" --restarts-log "$logs/restarts.jsonl")
done
