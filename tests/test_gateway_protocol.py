"""The gateway's pure parts: protocol transcripts, units, the seq cache, the link, subsampling,
the reset sequence. No bus, no sockets."""

from __future__ import annotations

import dataclasses
import itertools
import math
import random
from collections import deque

import numpy as np
import pytest

from services.common import geometry as g
from services.common import kinematics as kin
from services.common.pieces import assign_pieces, placement_of
from services.common.refusal import Refused
from services.gateway import protocol as proto
from services.gateway.reliability import Link, LinkTimeout, Seen, SeqCache
from services.gateway.reset import reset_teleports
from services.gateway.subsample import (
    TOLERANCE_M,
    MagnetStep,
    MoveStep,
    Step,
    max_deviation_m,
    subsample,
)
from services.planner import examples
from services.planner.core import Plan
from services.planner.trajectory import Samples


def answer(line: bytes) -> bytes:
    """What the robot side replies to a datagram without executing anything: the parse result
    as a canonical echo (`ok:<command>`) or the error reply, tagged like the request."""
    try:
        req = proto.parse(line)
    except Refused as exc:
        return proto.tag(proto.parse_tag(line), proto.error_reply(exc.code, exc.message))
    return proto.tag(req.seq, b"ok:" + proto.format_command(req.command).encode())


def code(line: bytes) -> str:
    reply = proto.parse_reply(answer(line))
    assert reply.kind == "err", reply
    return reply.code


# A point each arm reaches: above e4 (w) and e5 (b), 10 cm up; in uu, paper frame.
E4 = g.square_center("e4")
W_OK = f"{E4[0] * 5000:.1f},{-E4[1] * 5000:.1f},500"

TRANSCRIPT = [
    (b"r", b"ok:r"),
    (b" r \n", b"ok:r"),
    (b"i", b"ok:i"),
    (b"p,whiteking,e4", b"ok:p,whiteking1,e4"),
    (b"p , blackpawn5 , off", b"ok:p,blackpawn5,off"),
    (b"p,whitequeen2,d4", b"ok:p,whitequeen2,d4"),
    (b"m,w,1", b"ok:m,w,1"),
    (b"m,b,0", b"ok:m,b,0"),
    (b"17#r", b"17#ok:r"),
    (b"000042#m,b,1", b"42#ok:m,b,1"),
]


@pytest.mark.parametrize(("line", "reply"), TRANSCRIPT)
def test_transcript_valid(line: bytes, reply: bytes) -> None:
    assert answer(line) == reply


ERRORS = [
    (b"", "empty"),
    (b"   ", "empty"),
    (b"x", "unknown_command"),
    (b"ready", "unknown_command"),
    (b"R", "unknown_command"),
    (b"r,1", "field_count"),
    (b"i,", "field_count"),
    (b"p,whiteking1", "field_count"),
    (b"p,whiteking1,e4,e5", "field_count"),
    (b"a,w,1,2", "field_count"),
    (b"a,w,1,2,3,4", "field_count"),
    (b"m,w", "field_count"),
    (b"a,w,abc,0,500", "not_a_number"),
    (b"a,w,0,,500", "not_a_number"),
    (b"a,w,1_000,0,500", "not_a_number"),
    (b"a,w,0x10,0,500", "not_a_number"),
    (b"a,w,nan,0,500", "non_finite"),
    (b"a,w,0,NaN,500", "non_finite"),
    (b"a,w,0,0,inf", "non_finite"),
    (b"a,w,-Infinity,0,500", "non_finite"),
    (b"a,w,1e999,0,500", "non_finite"),
    (b"a,x," + W_OK.encode(), "unknown_arm"),
    (b"m,white,1", "unknown_arm"),
    (b"m,w,2", "bad_state"),
    (b"m,w,on", "bad_state"),
    (b"p,whiteking2,e4", "unknown_piece"),
    (b"p,greenpawn1,e4", "unknown_piece"),
    (b"p,whitepawn9,e4", "unknown_piece"),
    (b"p,whitequeen9,e4", "unknown_piece"),
    (b"p,whiteking,i9", "unknown_space"),
    (b"p,whiteking,E4", "unknown_space"),
    (b"p,whiteking,tray", "unknown_space"),
    (b"a,w,0,0,-1", "below_board"),
    (b"a,w,99999,0,500", "outside_workspace"),
    (b"a,w,0,0,5000", "outside_workspace"),  # 1 m up: above the quill's reach
    (b"a,b,0,-5000,500", "outside_workspace"),  # y = +1 m: behind black's shoulder, too far
    (b"x" * (proto.MAX_COMMAND_BYTES + 1), "oversize"),
    ("p,whitek\u00efng,e4".encode(), "non_ascii"),
    (b"\xff\xfe", "non_ascii"),
    (b"abc#r", "bad_seq"),
    (b"#r", "bad_seq"),
    (b"-1#r", "bad_seq"),
    (b"1234567890123456789#r", "bad_seq"),
]


@pytest.mark.parametrize(("line", "reason"), ERRORS)
def test_transcript_errors(line: bytes, reason: str) -> None:
    reply = answer(line)
    assert reply.startswith(b"err," + reason.encode()), reply
    assert reply.count(b",") == 1  # err,<reason>: the detail never adds a field


def test_tagged_errors_keep_their_tag() -> None:
    assert answer(b"7#a,w,nan,0,0").startswith(b"7#err,non_finite")
    assert answer(b"8#bogus").startswith(b"8#err,unknown_command")
    assert answer(b"9#a,w,0,0,-5").startswith(b"9#err,below_board")


def test_units_and_frame_exact() -> None:
    # x_uu = 5000 x, y_uu = -5000 y, z_uu = 5000 z (ARCHITECTURE.md)
    assert proto.m_to_uu(0.1, 0.2, 0.05) == pytest.approx((500.0, -1000.0, 250.0))
    assert proto.uu_to_m(500.0, -1000.0, 250.0) == pytest.approx((0.1, 0.2, 0.05))
    req = proto.parse(b"a,w," + W_OK.encode())
    cmd = req.command
    assert isinstance(cmd, proto.MoveArm)
    assert (cmd.x_m, cmd.y_m, cmd.z_m) == pytest.approx((E4[0], E4[1], 0.1))
    assert cmd.y_m < 0  # e4 is on white's side: y < 0 in the board frame, > 0 on the wire
    rng = random.Random(3)
    for _ in range(200):
        arm = rng.choice(g.ARM_IDS)
        spec = g.ARMS[arm]
        x, y, z = (rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.0, 0.25))
        if not kin.reachable(spec, x, y, z):
            continue
        back = proto.parse(proto.format_command(proto.MoveArm(arm, x, y, z)).encode()).command
        assert isinstance(back, proto.MoveArm)
        assert math.dist((back.x_m, back.y_m, back.z_m), (x, y, z)) < 1e-6


def test_reply_parsing() -> None:
    assert proto.parse_reply(b"ready") == proto.Reply(None, "ready")
    assert proto.parse_reply(b"5#ok") == proto.Reply(5, "ok")
    err = proto.parse_reply(b"6#err,occupied: square e4 is occupied")
    assert (err.seq, err.kind, err.code, err.detail) == (
        6,
        "err",
        "occupied",
        "square e4 is occupied",
    )
    img = bytes(range(250)) * 250
    assert proto.parse_reply(img) == proto.Reply(None, "image", img)
    assert proto.parse_reply(b"12#" + img) == proto.Reply(12, "image", img)
    with pytest.raises(Refused):
        proto.parse_reply(b"what")


def test_seq_cache_marks_replays_and_refuses_stale() -> None:
    cache = SeqCache(window=4, max_senders=2)
    a, b = ("127.0.0.1", 1), ("127.0.0.1", 2)
    assert cache.check(a, 10) == (Seen.NEW, None)
    assert cache.check(a, 10) == (Seen.RUNNING, None)
    cache.done(a, 10, b"ok")
    assert cache.check(a, 10) == (Seen.DONE, b"ok")
    assert cache.check(b, 10) == (Seen.NEW, None)  # per sender
    for s in range(11, 16):
        assert cache.check(a, s)[0] is Seen.NEW
    assert cache.check(a, 10) == (Seen.STALE, None)  # forgotten: never run twice
    cache.forget(a, 15)
    assert cache.check(a, 15)[0] is Seen.NEW


class LossyWire:
    """A scripted robot behind a lossy channel: drops, duplicates and reorders, both ways."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.now = 0.0
        self.cache = SeqCache()
        self.executed: list[str] = []
        self.inbox: deque[bytes] = deque()

    def clock(self) -> float:
        return self.now

    def send(self, datagram: bytes) -> None:
        if self.rng.random() < 0.3:
            return  # request lost
        req = proto.parse(datagram)
        assert req.seq is not None
        seen, stored = self.cache.check(("c", 1), req.seq)
        if seen is Seen.NEW:
            self.executed.append(proto.format_command(req.command))
            stored = b"ok"
            self.cache.done(("c", 1), req.seq, stored)
        reply = proto.tag(req.seq, stored or b"")
        for _ in range(2 if self.rng.random() < 0.2 else 1):
            if self.rng.random() >= 0.3:
                if self.rng.random() < 0.3 and self.inbox:
                    self.inbox.insert(self.rng.randrange(len(self.inbox)), reply)
                else:
                    self.inbox.append(reply)

    def receive(self, timeout_s: float) -> bytes | None:
        if self.inbox:
            return self.inbox.popleft()
        self.now += timeout_s
        return None


def test_link_over_a_lossy_wire_runs_each_command_once() -> None:
    wire = LossyWire(random.Random(7))
    link = Link(wire.send, wire.receive, wire.clock, first_seq=1000, resend_s=0.2)
    sent = [f"m,w,{i % 2}" for i in range(300)]
    for text in sent:
        assert link.exchange(text, deadline_s=30.0).kind == "ok"
    assert wire.executed == sent
    assert link.stats.commands == 300 and link.stats.resends > 0


def test_link_times_out() -> None:
    now = [0.0]

    def receive(t: float) -> bytes | None:
        now[0] += t
        return b"99#ok"  # a stray reply of another seq, then silence

    link = Link(lambda _d: None, receive, lambda: now[0], first_seq=1, resend_s=0.25)
    with pytest.raises(LinkTimeout):
        link.exchange("r", deadline_s=1.0)
    assert link.stats.datagrams == 4 and link.stats.timeouts == 1


def test_subsample_pick_place_keeps_stops_magnet_and_path() -> None:
    traj = examples.pick_place("w", "e2", "e4")
    steps = subsample(traj)
    moves = [s for s in steps if isinstance(s, MoveStep)]
    magnets = [s.on for s in steps if isinstance(s, MagnetStep)]
    assert magnets == [True, False]
    # Straight segments stopping at each waypoint: just the waypoints (rest, above, grip,
    # above, above, release, above, rest).
    assert len(moves) == 8
    assert max_deviation_m(traj, steps) <= 0.002
    grip = steps.index(MagnetStep(True))
    before = steps[grip - 1]
    assert isinstance(before, MoveStep)
    assert math.dist((before.x_m, before.y_m), g.square_center("e2")) < 1e-6


def test_subsample_curved_path_within_tolerance() -> None:
    from schemas.messages import ArmTrajectory, TrajectoryPoint

    spec = g.ARMS["b"]
    pts = []
    for k in range(1001):  # a quarter circle at constant speed, 2 s
        a = math.pi / 2 * k / 1000
        x, y, z = 0.1 * math.cos(a), 0.1 * math.sin(a), 0.15
        j = kin.inverse(spec, x, y, z)
        pts.append(
            TrajectoryPoint(
                t_s=k * 0.002,
                x_m=x,
                y_m=y,
                z_m=z,
                shoulder_rad=j.shoulder_rad,
                elbow_rad=j.elbow_rad,
                quill_m=j.quill_m,
            )
        )
    traj = ArmTrajectory(arm="b", sample_period_s=0.002, points=tuple(pts))
    for tol in (0.004, 0.002, 0.0005):
        steps = subsample(traj, tolerance_m=tol)
        assert max_deviation_m(traj, steps) <= tol
        assert 2 < len(steps) < 60


def test_reset_sequence_sets_up_position_with_packed_trays() -> None:
    fen = "4k3/8/8/8/8/8/4P3/QQ2K3 w - - 0 1"  # two white queens: one from the reserve
    plan = reset_teleports(fen)
    assignment = assign_pieces(placement_of(fen))
    board: dict[str, str] = {}
    trays: dict[str, dict[int, str]] = {"w": {}, "b": {}}

    def lift(piece: str) -> None:
        for tray in trays.values():
            for s, p in list(tray.items()):
                if p == piece:
                    del tray[s]

    def off(piece: str) -> None:
        lift(piece)
        board.pop(next((sq for sq, p in board.items() if p == piece), ""), None)
        tray = trays["b" if piece.startswith("white") else "w"]
        slot = next(s for s in range(g.TRAY_SLOTS) if s not in tray)
        tray[slot] = piece

    for piece, space in plan:
        if space == "off":
            off(piece)
        else:
            assert space not in board
            lift(piece)
            board[space] = piece
    assert board == assignment
    for tray in trays.values():
        assert sorted(tray) == list(range(len(tray)))
    # 4 white pieces on the board, one of them from the reserve; 1 black piece
    assert len(trays["b"]) == 16 - 3 and len(trays["w"]) == 16 - 1


@pytest.mark.parametrize("case", ["quiet", "capture", "castle_w_king", "promotion"])
def test_subsample_planner_trajectories(case: str) -> None:
    from services.planner import examples

    traj = examples.planned(case).trajectory
    steps = subsample(traj)
    assert max_deviation_m(traj, steps) <= TOLERANCE_M
    assert [s.on for s in steps if isinstance(s, MagnetStep)] == [e.on for e in traj.magnet_events]
    end = traj.points[-1]
    last = [s for s in steps if isinstance(s, MoveStep)][-1]
    assert math.dist((last.x_m, last.y_m, last.z_m), (end.x_m, end.y_m, end.z_m)) < 1e-9
    assert len(steps) < len(traj.points) / 20


def _chord_samples(plan: Plan, steps: list[Step], step_m: float = 0.001) -> Samples:
    """The straight chords between the `a` targets, every `step_m`, as planner Samples: each
    point in the planned segment (board state, excluded space, carried piece) of the planned
    sample nearest to it between the chord's ends; joints by IK (raises if unreachable)."""
    from services.planner.trajectory import Samples

    xyz = plan.samples.xyz_m
    kept: list[int] = []
    for s in steps:
        if isinstance(s, MoveStep):
            start = kept[-1] if kept else 0
            hits = np.nonzero(np.all(xyz[start:] == (s.x_m, s.y_m, s.z_m), axis=1))[0]
            kept.append(start + int(hits[0]))
    pts, seg = [xyz[kept[0]]], [int(plan.samples.segment[kept[0]])]
    for a, b in itertools.pairwise(kept):
        n = max(1, math.ceil(float(np.linalg.norm(xyz[b] - xyz[a])) / step_m))
        for k in range(1, n + 1):
            p = xyz[a] + (xyz[b] - xyz[a]) * k / n
            near = a + int(np.argmin(np.linalg.norm(xyz[a : b + 1] - p, axis=1)))
            pts.append(p)
            seg.append(int(plan.samples.segment[near]))
    spec = g.ARMS[plan.trajectory.arm]
    joints = [kin.inverse(spec, *p) for p in pts]
    return Samples(
        period_s=plan.samples.period_s,
        t_s=np.arange(len(pts), dtype=np.float64) * plan.samples.period_s,
        xyz_m=np.array(pts),
        joints=np.array([(j.shoulder_rad, j.elbow_rad, j.quill_m) for j in joints]),
        segment=np.array(seg, dtype=np.int64),
        magnet_events=(),
    )


def test_paper_chords_keep_the_planners_clearance() -> None:
    """The `a` stream cuts the planned corners by up to TOLERANCE_M: the planner's own checks
    (clearance above and beside every standing piece, the resting arm, the board), with its
    margins less that tolerance, must still pass on the straight chords the paper robot
    drives, for every kind of move."""
    from services.planner import examples, safety

    config = dataclasses.replace(
        examples.CONFIG,
        clearance_m=examples.CONFIG.clearance_m - TOLERANCE_M,
        near_clearance_m=examples.CONFIG.near_clearance_m - TOLERANCE_M,
        lateral_clearance_m=examples.CONFIG.lateral_clearance_m - TOLERANCE_M,
    )
    for name in examples.CASES:
        plan = examples.planned(name)
        chords = _chord_samples(plan, subsample(plan.trajectory))
        arm = plan.trajectory.arm
        safety.check_above_board(chords)
        safety.check_clearance(chords, plan.segments, plan.path.obstacle_sets, config)
        safety.check_other_arm(g.ARMS[arm], g.ARMS["b" if arm == "w" else "w"], chords, config)
    # The check bites: chords ten times as loose pass a castling's magnet over its king.
    castle = examples.planned("castle_w_king")
    loose = _chord_samples(castle, subsample(castle.trajectory, tolerance_m=10 * TOLERANCE_M))
    with pytest.raises(Refused, match="vs king on g1") as err:
        safety.check_clearance(loose, castle.segments, castle.path.obstacle_sets, config)
    assert err.value.code == "clearance"


# --- dialects, plans, restarts, the paper link ------------------------------------------------


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"17#r", "tag_refused"),
        (b"0#m,w,1", "tag_refused"),
        (b"s,w,1,0,1,0,0,1000,500", "unknown_command"),
        (b"g,w,1", "unknown_command"),
        (b"p,whitequeen2,reserve", "unknown_space"),
    ],
)
def test_paper_dialect_refuses_everything_beyond_table_3(line: bytes, reason: str) -> None:
    with pytest.raises(Refused) as err:
        proto.parse(line, "paper")
    assert err.value.code == reason
    for plain in (b"r", b"i", b"p,whiteking,e4", b"m,w,1", b"a,w," + W_OK.encode()):
        assert proto.parse(plain, "paper").seq is None


def test_plan_commands_parse_and_round_trip() -> None:
    x, y, z = proto.m_to_uu(E4[0], E4[1], 0.1)
    line = f"5#s,w,42,1,3,0,{x},{y},{z},m,0.5,1,1.25,{x},{y},{z + 10}".encode()
    req = proto.parse(line)
    chunk = req.command
    assert isinstance(chunk, proto.PlanChunk) and req.seq == 5
    assert (chunk.arm, chunk.plan, chunk.index, chunk.count) == ("w", 42, 1, 3)
    assert chunk.magnet == ((0.5, True),) and len(chunk.points) == 2
    assert chunk.points[1][3] == pytest.approx(0.102)
    assert proto.parse(proto.format_command(chunk).encode()).command == chunk
    assert proto.parse(b"g,b,7").command == proto.RunPlan("b", 7)
    assert proto.parse(b"p,whitequeen2,reserve").command == proto.Teleport("whitequeen2", "reserve")
    for bad, reason in [
        (b"s,w,1,3,3,0,0,1000,500", "bad_plan"),  # chunk >= count
        (f"s,w,1,0,1,1,{x},{y},{z},0.5,{x},{y},{z}".encode(), "bad_plan"),
        (b"s,w,1,0,1,0,0,1000", "field_count"),
        (f"s,w,1,0,1,0,{x},{y},-5".encode(), "below_board"),
        (b"g,w,-1", "bad_plan"),
    ]:
        with pytest.raises(Refused) as err:
            proto.parse(bad)
        assert err.value.code == reason, bad


@pytest.mark.parametrize("case", ["quiet", "capture", "castle_w_king", "promotion"])
def test_plan_keeps_path_timing_and_magnet_through_the_wire(case: str) -> None:
    import numpy as np

    from services.gateway import plan
    from services.planner import examples

    traj = examples.planned(case).trajectory
    parts = plan.chunks(traj.arm, 9, traj)
    wire = [proto.format_command(c).encode() for c in parts]
    assert all(len(d) + plan.TAG_ROOM <= proto.MAX_COMMAND_BYTES for d in wire)
    store = plan.PlanStore()
    for d in reversed(wire):  # any order
        c = proto.parse(d).command
        assert isinstance(c, proto.PlanChunk)
        store.add("me", c)
    points, magnet = store.take("me", traj.arm, 9)
    rebuilt = plan.to_trajectory(traj.arm, points, magnet, geo=g.PAPER)
    assert rebuilt.points[-1].t_s == pytest.approx(traj.points[-1].t_s, abs=1e-4)
    assert [e.on for e in rebuilt.magnet_events] == [e.on for e in traj.magnet_events]
    for a, b in zip(rebuilt.magnet_events, traj.magnet_events, strict=True):
        assert a.t_s == pytest.approx(b.t_s, abs=1e-4)  # the dwell is kept
    t = np.array([p.t_s for p in rebuilt.points])
    xyz = np.array([(p.x_m, p.y_m, p.z_m) for p in rebuilt.points])
    worst = max(
        math.dist([float(np.interp(p.t_s, t, xyz[:, k])) for k in range(3)], (p.x_m, p.y_m, p.z_m))
        for p in traj.points
    )
    assert worst <= plan.PLAN_TOLERANCE_M + 1e-5  # at the planned time, not just on the path
    assert len(wire) < len(subsample(traj)) / 4
    with pytest.raises(Refused) as err:
        store.take("me", traj.arm, 9)  # run once, then gone
    assert err.value.code == "unknown_plan"
    store.add("me", proto.parse(wire[0]).command)  # type: ignore[arg-type]
    if len(wire) > 1:
        with pytest.raises(Refused) as err:
            store.take("me", traj.arm, 9)
        assert err.value.code == "incomplete_plan"


def test_seq_cache_recognises_a_restarted_controller() -> None:
    cache = SeqCache(restart_gap=8)
    a = ("127.0.0.1", 1)
    for seq in range(1, 21):
        assert cache.check(a, seq, b"m,w,1")[0] is Seen.NEW
        cache.done(a, seq, b"ok")
    assert cache.check(a, 19, b"m,w,1") == (Seen.DONE, b"ok")  # a late duplicate
    assert cache.check(a, 1, b"m,w,1")[0] is Seen.NEW  # 19 below the highest: a restart
    assert cache.restarts == 1
    cache.done(a, 1, b"ok")
    assert cache.check(a, 2, b"p,whitepawn5,e4")[0] is Seen.NEW  # now a fresh log
    cache.done(a, 2, b"ok")
    assert cache.check(a, 2, b"p,whitepawn5,e4") == (Seen.DONE, b"ok")
    assert cache.check(a, 1, b"m,w,0")[0] is Seen.NEW  # known seq, other command: restart
    assert cache.restarts == 2


def test_seq_cache_is_bounded_in_bytes() -> None:
    cache = SeqCache(max_bytes=300_000)
    image = bytes(proto.IMAGE_BYTES)
    for sender in range(3):
        for seq in range(50):
            cache.check(("h", sender), 1000 + seq, b"i")
            cache.done(("h", sender), 1000 + seq, image)
            assert cache.bytes <= 300_000
    assert cache.check(("h", 2), 1049, b"i") == (Seen.DONE, image)  # the newest is kept
    assert cache.check(("h", 2), 1040, b"i")[0] is Seen.STALE  # an old one was forgotten


class SequentialRobot:
    """A Table 3 robot that knows no tags, behind a wire that loses, duplicates and delays
    datagrams (by up to `late_s`, so they overtake each other). It executes one datagram at a
    time in arrival order, and replies when done: an `a` to a new point takes up to `lag_s`
    (a copy at the point it is at, nothing), an `r` up to `lag_s` / 2 (a busy robot).
    Every `i` answers a distinct frame counter, so a stale image would show."""

    def __init__(self, rng: random.Random, late_s: float = 0.05, lag_s: float = 0.0):
        self.rng = rng
        self.late_s = late_s
        self.lag_s = lag_s
        self.now = 0.0
        self.to_robot: list[tuple[float, bytes]] = []
        self.to_host: list[tuple[float, bytes]] = []
        self.state = {"w": "", "b": ""}
        self.frames = 0
        self.log: list[str] = []
        self.job: tuple[float, bytes] | None = None
        """(time it is done, datagram) of the command running."""

    def clock(self) -> float:
        return self.now

    def _post(self, queue: list[tuple[float, bytes]], data: bytes) -> None:
        if self.rng.random() < 0.3:
            return
        for _ in range(2 if self.rng.random() < 0.2 else 1):
            queue.append((self.now + self.rng.uniform(0.0, self.late_s), data))

    def send(self, datagram: bytes) -> None:
        self._post(self.to_robot, datagram)

    def _takes_s(self, text: str) -> float:
        if text.startswith("a"):
            return 0.0 if self.state[text[2]] == text else self.rng.uniform(0.0, self.lag_s)
        return self.rng.uniform(0.0, self.lag_s / 2) if text.startswith("r") else 0.0

    def _run_robot(self) -> None:
        while True:
            if self.job is not None:
                if self.job[0] > self.now:
                    return
                data = self.job[1]
                self.job = None
                cmd = proto.parse(data, "paper").command
                text = data.decode()
                self.log.append(text)
                if isinstance(cmd, proto.GetImage):
                    self.frames += 1
                    reply = self.frames.to_bytes(4, "big") * (proto.IMAGE_BYTES // 4)
                elif isinstance(cmd, proto.Ready):
                    reply = b"ready"
                else:
                    self.state[text[2]] = text
                    reply = b"ok"
                self._post(self.to_host, reply)
            self.to_robot.sort()
            if not (self.to_robot and self.to_robot[0][0] <= self.now):
                return
            data = self.to_robot.pop(0)[1]
            self.job = (self.now + self._takes_s(data.decode()), data)

    def receive(self, timeout_s: float) -> bytes | None:
        end = self.now + timeout_s
        while True:
            self._run_robot()
            self.to_host.sort()
            if self.to_host and self.to_host[0][0] <= self.now:
                return self.to_host.pop(0)[1]
            if self.now >= end:
                return None
            self.now = min(end, self.now + 0.005)


@pytest.mark.parametrize("lag_s", [0.0, 0.2])
def test_paper_link_never_takes_a_late_reply_for_the_next_command(lag_s: float) -> None:
    from services.gateway.reliability import PaperLink

    robot = SequentialRobot(random.Random(4), lag_s=lag_s)
    link = PaperLink(robot.send, robot.receive, robot.clock, resend_s=0.06, settle_s=0.06)
    frames = 0
    sent: list[str] = []
    for k in range(200):
        # Images every fifth command, sometimes two in a row or with an `r` between (an
        # `i`'s flush waits for the next command, and runs only before another `i`).
        queries = ("i",) * (k % 5 == 0) + ("i",) * (k % 15 == 0) + ("r", "i") * (k % 10 == 5)
        for query in queries:
            reply = link.exchange(query, deadline_s=30)
            if query == "r":
                assert reply.kind == "ready"
                continue
            frame = int.from_bytes(reply.body[:4], "big")
            assert frame > frames  # a fresh image, never a leftover of an earlier `i`
            frames = frame
        arm = "wb"[k % 2]
        text = f"a,{arm},0.000,{-1000 if arm == 'w' else 1000}.000,{400 + k}.000"
        sent.append(text)
        assert link.exchange(text, deadline_s=30).kind == "ok"
        assert robot.state[arm] == text  # done when acknowledged: no late `ok` passed for it
    assert link.stats.resends > 20 and link.stats.probes > 10
    images = link.stats.by_command["i"]
    assert images > 40 and link.stats.probes < link.stats.commands  # i's flushes put off
    # Copies ran (resends), but never one after a later command: the order held.
    order = [sent.index(c) for c in robot.log if c.startswith("a")]
    assert len(order) > len(sent) and order == sorted(order)


def test_reset_sends_reserve_pieces_home_in_the_tagged_dialect() -> None:
    fen = "4k3/8/8/8/8/8/4P3/QQ2K3 w - - 0 1"
    tagged = reset_teleports(fen, reserve_home=True)
    paper = reset_teleports(fen)
    used = set(assign_pieces(placement_of(fen)).values())
    home = [p for p, s in tagged if s == "reserve"]
    assert home == [n for n in g.RESERVE_PIECES if n not in used] and len(home) == 19
    assert tagged[len(home) :] == paper and all(s != "reserve" for _, s in paper)


def test_links_resend_after_busy_instead_of_taking_it_as_the_answer() -> None:
    from services.gateway.reliability import PaperLink

    now = [0.0]
    sent: list[bytes] = []
    replies: list[bytes] = []

    def send(d: bytes) -> None:
        sent.append(d)
        body = (
            b"ready"
            if d.endswith(b"r")
            else (b"err,busy: 64 commands are waiting" if len(sent) == 1 else b"ok")
        )
        seq = proto.parse_tag(d)
        replies.append(proto.tag(seq, body))

    def receive(t: float) -> bytes | None:
        if replies:
            return replies.pop(0)
        now[0] += t
        return None

    paper = PaperLink(send, receive, lambda: now[0], resend_s=0.1, settle_s=0.05)
    assert paper.exchange("m,w,1", deadline_s=5).kind == "ok"
    assert sent[:2] == [b"m,w,1", b"m,w,1"]  # busy: sent again, not given up
    sent.clear()
    tagged = Link(send, receive, lambda: now[0], first_seq=7, resend_s=0.1)
    assert tagged.exchange("m,w,0", deadline_s=5).kind == "ok"
    assert sent == [b"7#m,w,0", b"7#m,w,0"]
