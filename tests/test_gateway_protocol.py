"""The gateway's pure parts: protocol transcripts, units, the seq cache, the link, subsampling,
the reset sequence. No bus, no sockets."""

from __future__ import annotations

import math
import random
from collections import deque

import pytest

from services.common import geometry as g
from services.common import kinematics as kin
from services.common.pieces import assign_pieces, placement_of
from services.gateway import protocol as proto
from services.gateway.reliability import Link, LinkTimeout, Seen, SeqCache
from services.gateway.reset import reset_teleports
from services.gateway.subsample import MagnetStep, MoveStep, max_deviation_m, subsample
from services.sim import motion


def answer(line: bytes) -> bytes:
    """What the robot side replies to a datagram without executing anything: the parse result
    as a canonical echo (`ok:<command>`) or the error reply, tagged like the request."""
    try:
        req = proto.parse(line)
    except proto.ParseError as exc:
        return proto.tag(proto.parse_tag(line), proto.error_reply(exc.code, exc.detail))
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
    assert answer(b"9#a,w,0,0,-5") .startswith(b"9#err,below_board")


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
        arm = rng.choice("wb")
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
    assert (err.seq, err.kind, err.code, err.detail) == (6, "err", "occupied",
                                                         "square e4 is occupied")
    img = bytes(range(250)) * 250
    assert proto.parse_reply(img) == proto.Reply(None, "image", img)
    assert proto.parse_reply(b"12#" + img) == proto.Reply(12, "image", img)
    with pytest.raises(proto.ParseError):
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
    spec = g.ARMS["w"]
    traj = motion.pick_place_trajectory("w", spec.rest_xyz_m, g.square_center("e2"),
                                        g.PIECES["pawn"].height_m, g.square_center("e4"))
    steps = subsample(traj)
    moves = [s for s in steps if isinstance(s, MoveStep)]
    magnets = [s.on for s in steps if isinstance(s, MagnetStep)]
    assert magnets == [True, False]
    assert len(moves) == 7  # straight segments stopping at each waypoint: just the waypoints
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
        pts.append(TrajectoryPoint(t_s=k * 0.002, x_m=x, y_m=y, z_m=z,
                                   shoulder_rad=j.shoulder_rad, elbow_rad=j.elbow_rad,
                                   quill_m=j.quill_m))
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

    def off(piece: str) -> None:
        for tray in trays.values():
            for s, p in list(tray.items()):
                if p == piece:
                    del tray[s]
        board.pop(next((sq for sq, p in board.items() if p == piece), ""), None)
        tray = trays["b" if piece.startswith("white") else "w"]
        slot = next(s for s in range(g.TRAY_SLOTS) if s not in tray)
        tray[slot] = piece

    for piece, space in plan:
        if space == "off":
            off(piece)
        else:
            assert space not in board
            for tray in trays.values():
                for s, p in list(tray.items()):
                    if p == piece:
                        del tray[s]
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
    assert max_deviation_m(traj, steps) <= 0.002
    assert [s.on for s in steps if isinstance(s, MagnetStep)] == [
        e.on for e in traj.magnet_events]
    end = traj.points[-1]
    last = [s for s in steps if isinstance(s, MoveStep)][-1]
    assert math.dist((last.x_m, last.y_m, last.z_m), (end.x_m, end.y_m, end.z_m)) < 1e-9
    assert len(steps) < len(traj.points) / 20
