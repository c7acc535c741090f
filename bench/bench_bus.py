"""Bus figures (not a test): plan round trip through a real Zenoh router, today's wire path vs
the old one, in the same run; and the codec cost of a trajectory and of an image.

    .venv/bin/python bench/bench_bus.py [--repeat N]

New path: bus.Service on both ends (binary float64 columns for trajectories, each reply parsed
once). Old path, the baseline: the same planner behind a raw queryable that answers plain JSON,
and a client that parses the reply twice (once for its kind, once to decode), as before. Round
trip minus the planner's own compute (PlanReply.plan_ms) is the bus + codec cost.
"""

from __future__ import annotations

import argparse
import base64
import json
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import zenoh
from quantiles import percentile

from schemas import keys
from schemas.messages import (
    DetectMoveRequest,
    Empty,
    Image,
    PlanReply,
    PlanRequest,
    ReadyReply,
)
from services.common import bus
from services.planner.adapter import plan_reply
from services.planner.examples import CASES, CONFIG

OLD_KEY = "bench/old/plan"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--listen", endpoint],
                              stdout=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        run(endpoint, args.repeat)
    finally:
        router.terminate()
        router.wait(timeout=20)
    return 0


def run(endpoint: str, repeat: int) -> None:
    options = bus.BusOptions(connect=(endpoint,))
    server = bus.Service("bench_planner", options)
    server.serve_route(keys.Routes.PLANNER_PLAN, lambda req: plan_reply(req, CONFIG)[0])

    def old_answer(query: zenoh.Query) -> None:
        payload = query.payload
        req = PlanRequest.from_json(payload.to_bytes() if payload is not None else b"")
        query.reply(OLD_KEY, plan_reply(req, CONFIG)[0].to_json())

    old = server.session.declare_queryable(OLD_KEY, old_answer)
    worker = threading.Thread(target=server.serve, daemon=True)
    worker.start()
    client = bus.Service("bench_client", options)
    time.sleep(0.5)
    rows: dict[str, list[tuple[float, float]]] = {"new": [], "old": []}
    for _ in range(repeat):
        for req in CASES.values():
            t0 = time.perf_counter()
            reply = client.request(keys.Routes.PLANNER_PLAN, req, PlanReply, timeout_s=30.0)
            rows["new"].append(((time.perf_counter() - t0) * 1000, reply.plan_ms))
            t0 = time.perf_counter()
            data = next(iter(client.session.get(OLD_KEY, payload=req.to_json(),
                                                timeout=30.0))).ok
            assert data is not None
            raw = data.payload.to_bytes()
            json.loads(raw).get("kind")  # the old path looked at the kind first
            reply = PlanReply.from_json(raw)
            rows["old"].append(((time.perf_counter() - t0) * 1000, reply.plan_ms))
    print(f"plan round trip over {len(rows['new'])} requests ({len(CASES)} example moves), "
          "ms: p50 (p95)")
    print(f"{'path':5} {'round trip':>14} {'compute':>14} {'round trip - compute':>22}")
    for name, values in rows.items():
        trip = [r for r, _ in values]
        compute = [c for _, c in values]
        extra = [r - c for r, c in values]
        print(f"{name:5} {statistics.median(trip):7.1f} ({percentile(trip, 0.95):5.1f}) "
              f"{statistics.median(compute):7.1f} ({percentile(compute, 0.95):5.1f}) "
              f"{statistics.median(extra):14.1f} ({percentile(extra, 0.95):5.1f})")
    small_round_trip(server, client)
    old.undeclare()
    server.stop()
    worker.join(timeout=5)
    client.close()
    server.close()
    img = Image(width_px=250, height_px=250, encoding="mono8", stamp_s=0.0,
                data_b64=base64.b64encode(bytes(range(250)) * 250).decode("ascii"))
    detect = DetectMoveRequest(fen_before="8/8/8/8/8/8/8/8 w - - 0 1", image_before=img,
                               image_after=img)
    for name, encode, decode in (("JSON", detect.to_json, DetectMoveRequest.from_json),
                                 ("wire", detect.to_wire, DetectMoveRequest.from_wire)):
        t0 = time.perf_counter()
        for _ in range(20):
            decode(encode())
        print(f"detect request (two 250x250 images), {name}: encode+decode "
              f"{(time.perf_counter() - t0) / 20 * 1000:.2f} ms, {len(encode()) / 1000:.0f} kB")


def small_round_trip(server: bus.Service, client: bus.Service, n: int = 400) -> None:
    """A tiny request (ready?) both ways, alternated: bus.request (no consolidation, replies
    through a callback into a queue so that Progress can move its deadline) against a plain
    querier's first reply with Zenoh's default consolidation and a fixed timeout (the path
    before progress replies)."""
    server.serve_route(keys.Routes.ROBOT_READY,
                       lambda _req: ReadyReply(ready=True, backend="sim", stamp_s=0.0))
    key = client.key(keys.Routes.ROBOT_READY)
    plain = client.session.declare_querier(key, timeout=30.0, express=True)
    time.sleep(0.3)
    rows: dict[str, list[float]] = {"bus.request": [], "plain querier": []}
    for _ in range(n):
        t0 = time.perf_counter()
        client.request(keys.Routes.ROBOT_READY, Empty(), ReadyReply, timeout_s=30.0)
        rows["bus.request"].append((time.perf_counter() - t0) * 1e6)
        t0 = time.perf_counter()
        reply = next(iter(plain.get(payload=Empty().to_wire())))
        ReadyReply.from_wire(reply.ok.payload.to_bytes())
        rows["plain querier"].append((time.perf_counter() - t0) * 1e6)
    plain.undeclare()
    print(f"ready round trip over {n} requests each, alternated, us: p50 (p95)")
    for name, values in rows.items():
        print(f"  {name:14} {statistics.median(values):7.0f} ({percentile(values, 0.95):6.0f})")


if __name__ == "__main__":
    sys.exit(main())
