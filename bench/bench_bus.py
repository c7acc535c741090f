"""Bus figures (not a test): the codec against its hand-written baseline in the same run, in
process and as a plan round trip through a real Zenoh router; and bus.request's own cost.

    .venv/bin/python bench/bench_bus.py [--repeat N] [--baseline-rev REV]

The baseline is `schemas/codec.py` as of REV (the last hand-written JSON codec), loaded from
git into a module of its own, with today's `schemas/messages.py` defined on top of it: the same
messages, two codecs. The round trip answers each example move's precomputed plan from a raw
queryable, so that both paths differ only in the codec (the request's decode, the reply's
encode and decode). Last, a tiny request through bus.request (no consolidation, progress-aware)
against a plain querier's first reply.
"""

from __future__ import annotations

import argparse
import base64
import statistics
import subprocess
import sys
import threading
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import zenoh
from quantiles import percentile

from schemas import keys, messages
from schemas.messages import ArmState, DetectMoveRequest, Empty, Image, ReadyReply
from services.common import bus
from services.common.loopback import free_port as _free_port
from services.planner.adapter import plan_reply
from services.planner.examples import CASES, CONFIG

ROOT = Path(__file__).resolve().parent.parent
BASELINE_REV = "84c1bc2"
"""The last commit whose schemas/codec.py encoded and decoded JSON by hand."""


def baseline_messages(rev: str) -> types.ModuleType:
    """Today's messages on the codec of `rev` (a module named `_bench_baseline_messages`)."""

    def load(name: str, source: str) -> types.ModuleType:
        module = types.ModuleType(name)
        sys.modules[name] = module  # dataclasses resolve their type hints through it
        exec(compile(source, f"{rev}:{name}", "exec"), module.__dict__)
        return module

    codec = subprocess.run(
        ["git", "show", f"{rev}:schemas/codec.py"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    load("_bench_baseline_codec", codec)
    text = (ROOT / "schemas" / "messages.py").read_text()
    return load(
        "_bench_baseline_messages",
        text.replace("from schemas.codec import", "from _bench_baseline_codec import"),
    )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--baseline-rev", default=BASELINE_REV)
    args = parser.parse_args()
    old = baseline_messages(args.baseline_rev)
    replies = {name: plan_reply(req, CONFIG)[0] for name, req in CASES.items()}
    codec_in_process(old, replies, args.repeat)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "services.router", "--listen", endpoint], stdout=subprocess.DEVNULL
    )
    try:
        time.sleep(1.0)
        run(endpoint, old, replies, args.repeat)
    finally:
        router.terminate()
        router.wait(timeout=20)
    return 0


def _us(fn: Callable[[], object], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e6)
    return out


def codec_in_process(old: types.ModuleType, replies: dict[str, Any], repeat: int) -> None:
    """Encode + decode of typical payloads, baseline and msgspec codec alternated."""
    state = ArmState(
        arm="w",
        stamp_s=1.5,
        x_m=0.1,
        y_m=-0.2,
        z_m=0.05,
        shoulder_rad=0.3,
        elbow_rad=1.2,
        quill_m=0.04,
        magnet_on=True,
        holding=None,
    )
    img = Image(
        width_px=250,
        height_px=250,
        encoding="mono8",
        stamp_s=0.0,
        data_b64=base64.b64encode(bytes(range(250)) * 250).decode("ascii"),
    )
    detect = DetectMoveRequest(
        fen_before="8/8/8/8/8/8/8/4K3 w - - 0 1", image_before=img, image_after=img
    )
    plan = max(replies.values(), key=lambda r: len(r.trajectory.points))
    cases: list[tuple[str, Any, int]] = [
        ("arm_state wire", state, 2000),
        ("detect_move_request wire", detect, 50),
        (f"plan_reply wire ({len(plan.trajectory.points)} points)", plan, 200),
        ("plan_reply JSON", plan, 20),
        ("game_view wire", _game_view(), 2000),
    ]
    print(f"codec encode + decode in process, us: p50 (p95), over {repeat} rounds")
    print(f"  {'payload':34} {'baseline':>16} {'msgspec':>16}")
    for label, msg, n in cases:
        cls = type(msg)
        old_cls = getattr(old, cls.__name__)
        old_msg = old_cls.from_wire(msg.to_wire())  # packed points stay Records in both
        if label.endswith("JSON"):
            new_fn = lambda m=msg, c=cls: c.from_json(m.to_json())  # noqa: E731
            old_fn = lambda m=old_msg, c=old_cls: c.from_json(m.to_json())  # noqa: E731
        else:
            new_fn = lambda m=msg, c=cls: c.from_wire(m.to_wire())  # noqa: E731
            old_fn = lambda m=old_msg, c=old_cls: c.from_wire(m.to_wire())  # noqa: E731
        rows: dict[str, list[float]] = {"old": [], "new": []}
        for _ in range(repeat):
            rows["old"] += _us(old_fn, n // repeat or 1)
            rows["new"] += _us(new_fn, n // repeat or 1)
        print(
            f"  {label:34} "
            + " ".join(
                f"{statistics.median(v):8.1f} ({percentile(v, 0.95):6.1f})" for v in rows.values()
            )
        )


def _game_view() -> messages.GameView:
    return messages.GameView(
        game_id="g1",
        seq=40,
        fen="rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 1",
        ply=1,
        white="robot",
        black="human",
        start_fen="startpos",
        san_moves=("e4",) * 40,
        legal_moves_uci=("e7e5",) * 20,
        activity="waiting_for_you",
        clocks_s={"white": 300.0, "black": 299.5},
        engines={"white": "stockfish"},
    )


def run(endpoint: str, old: types.ModuleType, replies: dict[str, Any], repeat: int) -> None:
    options = bus.BusOptions(connect=(endpoint,))
    server = bus.Service("bench_planner", options)
    by_fen_move = {(r.fen, r.move_uci): replies[n] for n, r in CASES.items()}
    old_replies = {k: old.PlanReply.from_wire(v.to_wire()) for k, v in by_fen_move.items()}

    def answer(req_type: Any, table: dict[tuple[str, str], Any], key: str) -> Any:
        def handler(query: zenoh.Query) -> None:
            payload = query.payload
            req = req_type.from_wire(payload.to_bytes() if payload is not None else b"")
            query.reply(key, table[(req.fen, req.move_uci)].to_wire())

        return handler

    paths = {
        "baseline": ("bench/old/plan", old.PlanRequest, old.PlanReply, old_replies),
        "msgspec": ("bench/new/plan", messages.PlanRequest, messages.PlanReply, by_fen_move),
    }
    queryables = [
        server.session.declare_queryable(key, answer(req_t, table, key))
        for key, req_t, _, table in paths.values()
    ]
    worker = threading.Thread(target=server.serve, daemon=True)
    worker.start()
    client = bus.Service("bench_client", options)
    time.sleep(0.5)
    rows: dict[str, list[float]] = {name: [] for name in paths}
    for _ in range(repeat):
        for req in CASES.values():
            for name, (key, req_t, reply_t, _) in paths.items():
                wire = req_t.from_json(req.to_json()).to_wire()
                t0 = time.perf_counter()
                data = next(iter(client.session.get(key, payload=wire, timeout=30.0))).ok
                assert data is not None
                reply_t.from_wire(data.payload.to_bytes())
                rows[name].append((time.perf_counter() - t0) * 1000)
    print(
        f"plan round trip, precomputed plans, over {len(rows['msgspec'])} requests "
        f"({len(CASES)} example moves), ms: p50 (p95)"
    )
    for name, values in rows.items():
        print(f"  {name:9} {statistics.median(values):7.2f} ({percentile(values, 0.95):5.2f})")
    small_round_trip(server, client)
    for q in queryables:
        q.undeclare()
    server.stop()
    worker.join(timeout=5)
    client.close()
    server.close()


def small_round_trip(server: bus.Service, client: bus.Service, n: int = 400) -> None:
    """A tiny request (ready?) both ways, alternated: bus.request (no consolidation, replies
    through a callback into a queue so that Progress can move its deadline) against a plain
    querier's first reply with Zenoh's default consolidation and a fixed timeout."""
    server.serve_route(
        keys.Routes.ROBOT_READY, lambda _req: ReadyReply(ready=True, backend="sim", stamp_s=0.0)
    )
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
        assert reply.ok is not None
        ReadyReply.from_wire(reply.ok.payload.to_bytes())
        rows["plain querier"].append((time.perf_counter() - t0) * 1e6)
    plain.undeclare()
    print(f"ready round trip over {n} requests each, alternated, us: p50 (p95)")
    for name, values in rows.items():
        print(f"  {name:14} {statistics.median(values):7.0f} ({percentile(values, 0.95):6.0f})")


if __name__ == "__main__":
    sys.exit(main())
