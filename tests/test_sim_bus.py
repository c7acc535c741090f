"""The sim service over a real bus, from another process: commands, replies, error replies."""

from __future__ import annotations

import base64
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from schemas import keys
from schemas.codec import SCHEMA_VERSION
from schemas.messages import (
    ArmState,
    ArmTrajectory,
    Empty,
    ErrorReply,
    Image,
    MagnetCommand,
    MoveToPointCommand,
    OkReply,
    PiecePoses,
    ReadyReply,
    ResetCommand,
    TeleportCommand,
    TrajectoryDone,
    TrajectoryPoint,
)
from services.common import bus
from services.common import geometry as g
from services.common import kinematics as kin
from services.planner import examples
from services.replay.recording_file import entity_roots
from services.sim import model as sim_model
from tests.conftest import ROOT, free_port
from tests.placement import PLACEMENT_BOUND_MM

START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"
T = 30.0


def _req(session, route, msg, arm=None):  # type: ignore[no-untyped-def]
    return bus.request(session, keys.build(route, arm=arm), msg, route.value.reply, timeout_s=T)


def _refused(session, route, msg, arm=None) -> str:  # type: ignore[no-untyped-def]
    with pytest.raises(bus.BusError) as err:
        _req(session, route, msg, arm)
    assert err.value.reply is not None, err.value
    return f"{err.value.code}: {err.value.reply.message}"


def _truth(session) -> dict[str, tuple[float, float, float]]:  # type: ignore[no-untyped-def]
    poses = _req(session, keys.Routes.SIM_TRUTH, Empty())
    assert isinstance(poses, PiecePoses)
    return {p.piece: (p.x_m, p.y_m, p.z_m) for p in poses.poses}


@pytest.fixture()
def sim(start_service, bus_options):  # type: ignore[no-untyped-def]
    start_service("planner")  # times the point moves (`a`)
    start_service("sim", "--seed", "1")
    with bus.client_session(bus_options) as session:
        yield session


def test_ready_image_teleport_truth(sim) -> None:  # type: ignore[no-untyped-def]
    ready = _req(sim, keys.Routes.ROBOT_READY, Empty())
    assert isinstance(ready, ReadyReply) and ready.ready and ready.backend == "sim"
    ok = _req(sim, keys.Routes.ROBOT_TELEPORT, TeleportCommand(piece="whitepawn5", space="e4"))
    assert isinstance(ok, OkReply)
    assert math.dist(_truth(sim)["whitepawn5"][:2], g.square_center("e4")) < 1e-6
    img = _req(sim, keys.Routes.ROBOT_IMAGE, Empty())
    assert isinstance(img, Image) and (img.width_px, img.height_px) == (250, 250)
    pixels = np.frombuffer(base64.b64decode(img.data_b64), np.uint8).reshape(250, 250)
    cam = sim_model.CameraConfig()
    c, r = sim_model.board_to_pixel(cam, *g.square_center("e4"), g.PIECES["pawn"].height_m)
    assert pixels[int(r), int(c)] > 200  # a white pawn's top on e4
    _req(sim, keys.Routes.ROBOT_TELEPORT, TeleportCommand(piece="blackqueen", space="off"))
    assert math.dist(_truth(sim)["blackqueen1"][:2], g.tray_slot_xy("w", 0)) < 1e-6


def test_pick_and_place_with_move_to_and_magnet(sim) -> None:  # type: ignore[no-untyped-def]
    """The UDP path: `a` moves and `m` switches, one command at a time."""
    states: list[ArmState] = []
    sub = sim.declare_subscriber(
        keys.build(keys.Routes.ARM_STATE, arm="w"),
        lambda s: states.append(ArmState.from_json(s.payload.to_bytes())),
    )
    h = g.PIECES["pawn"].height_m
    (ex, ey), (fx, fy) = g.square_center("e2"), g.square_center("e4")
    for x, y, z, magnet in [
        (ex, ey, 0.15, None),
        (ex, ey, h, True),
        (ex, ey, 0.15, None),
        (fx, fy, 0.15, None),
        (fx, fy, h + 0.0005, False),
        (fx, fy, 0.15, None),
    ]:
        done = _req(
            sim, keys.Routes.ARM_MOVE_TO, MoveToPointCommand(arm="w", x_m=x, y_m=y, z_m=z), arm="w"
        )
        assert isinstance(done, TrajectoryDone)
        assert math.dist((done.final_x_m, done.final_y_m, done.final_z_m), (x, y, z)) < 1e-3
        if magnet is not None:
            ok = _req(sim, keys.Routes.ARM_MAGNET, MagnetCommand(arm="w", on=magnet), arm="w")
            assert "whitepawn5" in ok.detail
    truth = _truth(sim)
    assert math.dist(truth["whitepawn5"][:2], (fx, fy)) * 1e3 < PLACEMENT_BOUND_MM
    sub.undeclare()
    assert states and states[-1].arm == "w"
    # Both ends reachable, the line between them is not (it passes the shoulder): the
    # planner's refusal reaches the caller, and nothing moves.
    _req(
        sim,
        keys.Routes.ARM_MOVE_TO,
        MoveToPointCommand(arm="w", x_m=-0.15, y_m=-0.25, z_m=0.1),
        arm="w",
    )
    across = MoveToPointCommand(arm="w", x_m=0.15, y_m=-0.25, z_m=0.1)
    refusal = _refused(sim, keys.Routes.ARM_MOVE_TO, across, arm="w")
    assert refusal.startswith("unreachable: t=") and "elbow" in refusal, refusal
    assert _truth(sim) == truth


def test_point_move_without_a_planner_is_refused(start_service, bus_options) -> None:  # type: ignore[no-untyped-def]
    """The sim plans nothing itself: `a` with no planner on the bus is a refusal that names
    the planner, and works once one is up."""
    start_service("sim", "--seed", "1")
    move = MoveToPointCommand(arm="w", x_m=0.0, y_m=0.0, z_m=0.15)
    with bus.client_session(bus_options) as session:
        before = _truth(session)
        refusal = _refused(session, keys.Routes.ARM_MOVE_TO, move, arm="w")
        assert (
            refusal.startswith("no_planner: arm w: no planner")
            and "planner/straight_move" in refusal
        ), refusal
        assert _truth(session) == before
        start_service("planner")
        done = _req(session, keys.Routes.ARM_MOVE_TO, move, arm="w")
        assert math.dist((done.final_x_m, done.final_y_m, done.final_z_m), (0.0, 0.0, 0.15)) < 1e-3


def test_error_replies_name_the_fault_and_change_nothing(sim) -> None:  # type: ignore[no-untyped-def]
    before = _truth(sim)
    R = keys.Routes
    assert _refused(
        sim, R.ROBOT_TELEPORT, TeleportCommand(piece="whitepawn9", space="e4")
    ).startswith("unknown_piece: unknown piece 'whitepawn9'")
    assert _refused(
        sim, R.ROBOT_TELEPORT, TeleportCommand(piece="whitepawn5", space="e9")
    ).startswith("unknown_space: unknown space 'e9'")
    assert "occupied by whitepawn4" in _refused(
        sim, R.ROBOT_TELEPORT, TeleportCommand(piece="whitepawn5", space="d2")
    )
    assert _refused(
        sim, R.ROBOT_RESET, ResetCommand(fen="QQQQQQ2/8/8/8/8/8/8/k6K w - - 0 1")
    ).startswith("reserve_exhausted")
    assert _refused(sim, R.ROBOT_RESET, ResetCommand(fen="banana")).startswith("invalid_fen")
    # Unknown arm: the payload names arm "x" (the key grammar has no key for it).
    raw = json.dumps({"kind": "magnet", "schema_version": SCHEMA_VERSION, "arm": "x", "on": True})
    replies = list(sim.get(keys.build(R.ARM_MAGNET, arm="w"), payload=raw, timeout=T))
    err = ErrorReply.from_json(replies[0].ok.payload.to_bytes())
    assert err.code == "bad_request" and "'x'" in err.message and "arm" in err.message
    assert _refused(sim, R.ARM_MAGNET, MagnetCommand(arm="b", on=True), arm="w").startswith(
        "arm_mismatch"
    )
    assert _refused(
        sim, R.ARM_MOVE_TO, MoveToPointCommand(arm="w", x_m=0.0, y_m=0.0, z_m=-0.01), arm="w"
    ).startswith("below_board")
    assert "outside the reach" in _refused(
        sim, R.ARM_MOVE_TO, MoveToPointCommand(arm="w", x_m=0.0, y_m=0.5, z_m=0.1), arm="w"
    )
    # Trajectories: joint limit, velocity limit, start away from the arm.
    spec = g.ARMS["w"]
    rest = spec.rest_xyz_m
    good = examples.straight("w", rest, (0.0, 0.0, 0.15))
    pts = list(good.points)

    def with_points(points: list[TrajectoryPoint]) -> ArmTrajectory:
        return ArmTrajectory(arm="w", sample_period_s=good.sample_period_s, points=tuple(points))

    bad_quill = [
        *pts,
        TrajectoryPoint(
            t_s=pts[-1].t_s + 1.0,
            x_m=0.0,
            y_m=0.0,
            z_m=0.3,
            shoulder_rad=pts[-1].shoulder_rad,
            elbow_rad=pts[-1].elbow_rad,
            quill_m=0.3,
        ),
    ]
    assert _refused(sim, R.ARM_TRAJECTORY, with_points(bad_quill), arm="w").startswith(
        "joint_limit"
    )
    j = kin.inverse(spec, 0.15, 0.0, 0.15)
    x, y, z = kin.forward(spec, j)
    jump = [
        *pts,
        TrajectoryPoint(
            t_s=pts[-1].t_s + 0.002,
            x_m=x,
            y_m=y,
            z_m=z,
            shoulder_rad=j.shoulder_rad,
            elbow_rad=j.elbow_rad,
            quill_m=j.quill_m,
        ),
    ]
    assert "speed" in _refused(sim, R.ARM_TRAJECTORY, with_points(jump), arm="w")
    assert _refused(sim, R.ARM_TRAJECTORY, with_points(pts[len(pts) // 2 :]), arm="w").startswith(
        "bad_trajectory"
    )
    away = examples.straight("w", (0.0, 0.0, 0.15), (0.05, 0.0, 0.15))
    assert _refused(sim, R.ARM_TRAJECTORY, away, arm="w").startswith("bad_start")
    assert _truth(sim) == before
    done = _req(sim, R.ARM_TRAJECTORY, good, arm="w")
    assert isinstance(done, TrajectoryDone) and done.duration_s >= good.points[-1].t_s


def test_rerun_recording_and_clean_shutdown(  # type: ignore[no-untyped-def]
    start_service,
    bus_options,
    monkeypatch,
    tmp_path,
) -> None:
    start_service("planner")
    port = free_port()
    rrd = tmp_path / "recording.rrd"
    sink = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.recorder",
            "sink",
            "--port",
            str(port),
            "--save",
            str(rrd),
        ],
        cwd=ROOT,
    )
    monkeypatch.setenv("CHESSBOT_RERUN_URL", f"rerun+http://127.0.0.1:{port}/proxy")
    monkeypatch.setenv("CHESSBOT_RECORDING_ID", "test-sim")
    try:
        proc = start_service("sim", "--realtime", "1")
        with bus.client_session(bus_options) as session:
            done = _req(
                session,
                keys.Routes.ARM_MOVE_TO,
                MoveToPointCommand(arm="b", x_m=-0.3, y_m=0.2, z_m=0.2),
                arm="b",
            )
            assert done.duration_s > 0
            _req(session, keys.Routes.ROBOT_IMAGE, Empty())
        proc.terminate()
        assert proc.wait(timeout=20) == 0
    finally:
        sink.terminate()
        sink.wait(timeout=20)
    roots = entity_roots(rrd)
    assert {"scene", "motion"} <= roots
