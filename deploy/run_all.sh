#!/usr/bin/env bash
# The main job: set up on first use, start the bus and every service, play one game, stop
# everything, and say where the outputs are. Options per ../shared/ARCHITECTURE.md; the sim,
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
dialect=""
allow_remote=0
local_host=127.0.0.1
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
        --dialect) dialect="$2"; shift 2 ;;
        --allow-remote) allow_remote=1; shift ;;
        --local-host) local_host="$2"; shift 2 ;;
        -h|--help)
            awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; echo
            .venv/bin/python -m services.conductor --help
            exit 0 ;;
        *) conductor_args+=("$1"); shift ;;
    esac
done
if [ -n "$robot" ] && [ "$serve" -eq 1 ]; then
    echo "run_all: --robot and --serve exclude each other (--serve is the robot side)" >&2
    exit 2
fi
case "$robot" in
    ""|udp://*:*) ;;
    *) echo "run_all: --robot $robot: want udp://HOST:PORT[?dialect=paper|tagged]" >&2; exit 2 ;;
esac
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
supervisor_pid=""
cleanup() {
    local status=$?
    trap - EXIT INT TERM
    if [ -n "$supervisor_pid" ]; then
        kill -TERM "$supervisor_pid" 2>/dev/null || true
        wait "$supervisor_pid" 2>/dev/null || true
    fi
    if [ -f "$logs/restarts.jsonl" ] && [ -f "$game_dir/report.json" ]; then
        # The supervisor's restarts are faults of the run: they go into the report too.
        .venv/bin/python - "$game_dir/report.json" "$logs/restarts.jsonl" <<'PY' || true
import json, os, sys
report_path, restarts_path = sys.argv[1:]
report = json.load(open(report_path))
report["service_restarts"] = [json.loads(line) for line in open(restarts_path) if line.strip()]
tmp = report_path + ".tmp"
with open(tmp, "w") as f:
    json.dump(report, f, indent=1)
os.replace(tmp, report_path)
PY
    fi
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

# Every service runs under the supervisor, which restarts one that dies (issue 8).
services=(
    "router|-m services.router --listen $bus_endpoint"
    "sim|-m services.sim --bus $bus_endpoint --seed $seed --realtime $realtime"
    "vision|-m services.vision --bus $bus_endpoint"
    "planner|-m services.planner --bus $bus_endpoint"
    "solver|-m services.solver --bus $bus_endpoint${engine:+ --engine $(printf %q "$engine")}"
)
if [ -n "$robot" ]; then
    # No sim: the hardware gateway takes its place on the bus and drives the UDP robot (issue 7).
    services[1]="gateway-hardware|-m services.gateway --bus $bus_endpoint hardware --robot $(printf %q "$robot") --local-host $(printf %q "$local_host") --local-port ${CHESSBOT_GATEWAY_LOCAL_PORT:-8556}${dialect:+ --dialect $dialect}${CHESSBOT_GATEWAY_ARGS:+ $CHESSBOT_GATEWAY_ARGS}"
    if [ "$allow_remote" -eq 1 ]; then services[1]+=" --allow-remote"; fi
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
    services.append({"name": name, "argv": [py, *shlex.split(args)], "log": f"{logs}/{name}.log"})
print(json.dumps({"services": services, "max_restarts": 5}, indent=1))
PY
"$py" -m services.supervisor --spec "$logs/supervisor.json" >"$logs/supervisor.log" 2>&1 &
supervisor_pid=$!

if [ "$serve" -eq 1 ]; then
    echo "run_all: services up on $bus_endpoint; Ctrl-C stops them"
    wait "$supervisor_pid" || true
    supervisor_pid=""
    exit 0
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
    conductor_args=(--resume "$game_dir")
done
