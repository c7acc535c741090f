"""The sim on the bus: the MuJoCo World as a Robot (services.common.robot) behind the one
RobotAdapter, plus the sim's own routes (ground truth, faults) and its Rerun logging.

Handlers run one at a time on the service thread (bus.Service), so a motion blocks the other
routes until it is acknowledged: the robot does one thing at a time, like the paper's. While a
motion runs, arm states are published at ARM_STATE_RATE_HZ of sim time and the loop is paced to
`realtime` (0: as fast as possible, 1: wall clock). The sim executes trajectories and plans
none: a point move (UDP `a`) is timed by the planner over the bus (PLANNER_STRAIGHT_MOVE).

Rerun (docs/RECORDING.md): the scene under `scene/` (z up, metres); arms and every piece that
moved at recording.motion_hz() of sim time while an arm moves, resting pieces only when they
change; each trajectory's planned tip speed and joints under `motion/<arm>/` at the sim times
it runs, beside the executed ones. Samples are gathered while the sim steps and sent as one
rr.send_columns an entity when the command ends (and about once a second of wall time during a
slow motion): one row a sample at its own sim time, as one rr.log each would make, at a
fraction of the cost.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import rerun as rr

from schemas import keys
from schemas.codec import field_array
from schemas.messages import (
    ArmId,
    ArmState,
    ArmTrajectory,
    Empty,
    FaultCommand,
    HaltCommand,
    Image,
    OkReply,
    PiecePoses,
    SafetyQuery,
    SafetyReport,
    StraightMoveRequest,
    TrajectoryDone,
)
from services.common import bus, image_codec, recording
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.refusal import Refused
from services.common.robot import Backend, Progress, RobotAdapter, Xyz
from services.sim import look as sim_look
from services.sim import model as sim_model
from services.sim.live import LiveFrames
from services.sim.safety import WorkspaceSafety
from services.sim.world import World

log = logging.getLogger("chessbot.sim")


def _log_motion_series() -> None:
    """The joint and tip-speed series of each arm, executed (thick) and planned (thin)."""
    for arm in g.ARM_IDS:
        for kind in ("executed", "planned"):
            width = 1.0 if kind == "planned" else 2.5
            rr.log(
                f"motion/{arm}/joints/{kind}",
                rr.SeriesLines(
                    names=[f"{arm} {j} {kind}" for j in ("shoulder", "elbow", "quill")],
                    widths=width,
                ),
                static=True,
            )
            rr.log(
                f"motion/{arm}/tip_speed/{kind}",
                rr.SeriesLines(names=f"{arm} tip {kind}", widths=width),
                static=True,
            )


def _rgb8(rgb: tuple[float, float, float]) -> tuple[int, int, int]:
    return (int(rgb[0] * 255), int(rgb[1] * 255), int(rgb[2] * 255))


ARM_STATE_RATE_HZ = 20.0
"""Arm state publications per second of sim time while moving."""
STEPS_PER_CHUNK = 5
"""Physics steps between pacing checks (10 ms of sim time)."""
PIECE_LOG_M = 0.0005
"""A piece is logged again when it has moved this far (0.5 mm) since it was last logged."""
PLANNED_LOG_HZ = 30.0
"""Samples per second of sim time of the planned curves in the recording."""
ARM_LINK_RADIUS_M = 0.006
"""Line radius of the arm links in the 3D scene."""
MAX_MOTION_S = 300.0
"""A motion that runs longer than this (sim time) is aborted: every loop is bounded."""
HAND_LENGTH_M = 0.41
"""Fingertips to the forearm's end, as the Rerun scene draws the hand."""
PLANNER_TIMEOUT_S = 15.0
"""Bus timeout of a point move's trajectory from the planner (it answers in milliseconds; a
planner killed while it worked only ends by timing out)."""


def serve(
    world: World,
    service: bus.Service,
    *,
    realtime: float = 0.0,
    rerun_enabled: bool = False,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
    safety: WorkspaceSafety | None = None,
) -> RobotAdapter:
    """The world's robot routes and the sim's own routes on `service`; the adapter's tick
    publishes the arm states while idle. `safety`: the workspace monitor and the hand (a
    monitor that is off by default when not given)."""
    sim = SimRobot(
        world,
        service,
        realtime=realtime,
        rerun_enabled=rerun_enabled,
        sleep=sleep,
        clock=clock,
        safety=safety,
    )
    adapter = RobotAdapter(sim, service, geo=world.geo)
    adapter.serve_route(keys.Routes.SIM_TRUTH, sim.on_truth)
    adapter.serve_route(keys.Routes.SIM_FAULT, sim.on_fault)
    adapter.serve_route(keys.Routes.SIM_SAFETY, sim.on_safety)
    service.serve_route_at_once(keys.Routes.ROBOT_HALT, sim.on_halt)
    service.serve_route_at_once(keys.Routes.ROBOT_LIVE_IMAGE, sim.on_live_image)
    return adapter


@dataclass
class _ArmSamples:
    """An arm's recording rows gathered during a command, sent at its end (`_send_samples`)."""

    times_s: list[float] = field(default_factory=list)
    strips: list[list[tuple[float, float, float]]] = field(default_factory=list)
    tips: list[tuple[float, float, float]] = field(default_factory=list)
    magnet_on: list[bool] = field(default_factory=list)
    labels: list[str | None] = field(default_factory=list)
    joints: list[tuple[float, float, float]] = field(default_factory=list)
    speed_times_s: list[float] = field(default_factory=list)
    speeds: list[float] = field(default_factory=list)


class SimRobot:
    """A World as a Robot: commands, the paced motion loop, ground truth publication after
    each command, Rerun logging when `rerun_enabled`."""

    backend: Backend = "sim"

    def __init__(
        self,
        world: World,
        service: bus.Service,
        *,
        realtime: float = 0.0,
        rerun_enabled: bool = False,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
        safety: WorkspaceSafety | None = None,
    ):
        self.world = world
        self.safety = safety or WorkspaceSafety(world)
        """The workspace monitor and the spectator's hand (services/sim/safety.py)."""
        self.service = service
        self.realtime = realtime
        self.rerun_enabled = rerun_enabled
        self._sleep = sleep
        self._clock = clock
        self._next_state_s = 0.0
        self._arms_logged_s = -1.0
        self._pieces_logged = np.full((len(g.ALL_PIECES), 3), np.nan)
        """Where each piece (g.ALL_PIECES order) was when last sampled; NaN: never."""
        self._piece_samples: dict[int, tuple[list[float], list[np.ndarray]]] = {}
        self._staunton = world.look.piece_set == "staunton"
        """Log the pieces as their meshes, posed with their rotation (a SCARA turns a carried
        knight); the shapes set keeps its boxes placed by translation."""
        self._piece_quats: dict[int, list[np.ndarray]] = {}
        self._arm_samples: dict[str, _ArmSamples] = {}
        self._next_log_s = 0.0
        self._next_frame_s = 0.0
        self._safety_logged = 0
        self.live = LiveFrames()
        """Camera frames for robot/live_image, mid-motion too."""
        self._hand_shown = False
        self._last_tip: dict[str, tuple[float, tuple[float, float, float], tuple[float, ...]]] = {}
        if rerun_enabled:
            self._log_static()
            self._log_pieces()
            self._log_arms()
            self._send_samples()

    # --- Robot -----------------------------------------------------------------------------------

    @property
    def stamp_s(self) -> float:
        return self.world.time_s

    def ready(self) -> bool:
        """Always ready between commands (commands run one at a time)."""
        return True

    def image(self) -> np.ndarray:
        """One camera frame at the current sim time."""
        return self.world.render()

    def teleport(self, piece: str, space: str) -> str:
        """Move a piece by hand: a square, or `off` (the capturing arm's next tray slot)."""
        if self.safety.human_hand:
            where = self.world.move_by_hand(
                piece, space, on_step=self._log_human_step if self.rerun_enabled else None
            )
            if self.rerun_enabled:
                self._log_hand(self.world.time_s)
                self._send_samples()
        else:
            where = self.world.teleport(piece, space)
        self._after_command()
        return f"{g.canonical_piece(piece)} -> {where}"

    def reset(self, fen: str) -> str:
        """Set up a FEN position (start set, then reserve; the rest off the board)."""
        placed = self.world.reset(fen)
        self._after_command()
        return f"{len(placed)} pieces placed"

    def run_trajectory(self, traj: ArmTrajectory, progress: Progress) -> TrajectoryDone:
        """Follow a trajectory; done when it has run and settled."""
        self.world.start_trajectory(traj)
        if self.rerun_enabled:
            self._log_planned(traj)
        self.safety.begin_motion()
        try:
            return self._run_motion(traj.arm, progress)
        except Refused as exc:
            if exc.code == "workspace_occupied":
                self.world.abort_motion(traj.arm)
            raise
        finally:
            self.safety.end_motion()
            self._log_safety()

    def move_to(self, arm: ArmId, xyz: Xyz, progress: Progress) -> TrajectoryDone:
        """Straight jerk-limited move of the tip to a point, timed by the planner; its
        refusals (`unreachable`, `joint_velocity`) come back as they are, no planner on the
        bus is `no_planner`."""
        x, y, z = self.world.tip_xyz(arm)
        request = StraightMoveRequest(
            arm=arm,
            start_x_m=x,
            start_y_m=y,
            start_z_m=z,
            end_x_m=xyz[0],
            end_y_m=xyz[1],
            end_z_m=xyz[2],
        )
        try:
            traj = self.service.request(
                keys.Routes.PLANNER_STRAIGHT_MOVE,
                request,
                ArmTrajectory,
                timeout_s=PLANNER_TIMEOUT_S,
            )
        except bus.BusError as exc:
            if exc.reply is not None:
                raise Refused(exc.code, exc.reply.message) from None
            raise Refused(
                "no_planner",
                f"arm {arm}: no planner timed the point move "
                f"(the sim plans none; is the planner running?): {exc}",
            ) from None
        return self.run_trajectory(traj, progress)

    def magnet(self, arm: ArmId, on: bool) -> str:
        """Switch a magnet; on grips the piece directly under the tip, if any."""
        piece = self.world.set_magnet(arm, on)
        self._after_command()
        state = "on" if on else "off"
        return f"magnet {arm} {state}" + (f": {piece}" if piece else "")

    def arm_states(self) -> list[ArmState]:
        return [self.world.arm_state(arm) for arm in g.ARM_IDS]

    # --- the sim's own routes --------------------------------------------------------------------

    def on_truth(self, _msg: Empty) -> PiecePoses:
        """Ground truth of every piece (reports and tests only)."""
        return PiecePoses(stamp_s=self.world.time_s, poses=tuple(self.world.piece_poses()))

    def on_fault(self, msg: FaultCommand) -> OkReply:
        """Inject a physical fault (sim only; the hardware gateway has no such route)."""
        w = self.world
        if msg.fault == "nudge":
            detail = w.nudge(msg.piece, msg.dx_m, msg.dy_m)
        elif msg.fault == "drop_next_carry":
            detail = w.drop_next_carry(msg.arm, msg.drop_after_s)
        elif msg.fault == "place_between":
            detail = w.place_between(msg.piece, msg.x_m, msg.y_m)
        elif msg.fault == "jam":
            if msg.arm is None:
                raise Refused("bad_fault", "jam needs an arm")
            detail = w.jam(msg.arm)
        elif msg.fault == "intrusion":
            detail = self.safety.arm_intrusion(msg.square, msg.delay_s, msg.duration_s)
        elif msg.fault == "early_hand":
            detail = self.safety.arm_intrusion(
                msg.square, msg.delay_s, msg.duration_s, early_side=msg.arm or "w"
            )
        elif msg.fault == "early_move":
            detail = self.safety.arm_early_move(msg.piece, msg.square, msg.delay_s)
        elif msg.fault == "camera_loss":
            detail = self.safety.arm_camera_loss(msg.delay_s, msg.duration_s)
        else:
            self.safety.clear()
            detail = w.clear_faults()
        log.warning("fault injected: %s", detail)
        recording.set_sim_time(w.time_s)
        recording.note("sim", f"fault injected: {detail}", level="WARN")
        self._after_command()
        return OkReply(detail=detail, stamp_s=w.time_s)

    def on_halt(self, msg: HaltCommand) -> OkReply:
        """robot/halt, answered at once on Zenoh's thread (even mid-motion): the motion loop
        applies it between physics chunks."""
        detail = self.safety.command_halt(msg.halt)
        log.warning("%s%s", detail, f" ({msg.reason})" if msg.reason else "")
        return OkReply(detail=detail, stamp_s=self.world.time_s)

    def on_live_image(self, _msg: Empty) -> Image:
        """robot/live_image (Zenoh's thread): the next frame the sim's thread renders, mid-motion
        or at an idle tick (services/sim/live.py)."""
        return image_codec.encode(self.live.ask(), self.world.time_s)

    def idle(self) -> None:
        """The service thread's idle tick: frames for robot/live_image asks."""
        self.live.serve(self.world.render)

    def on_safety(self, msg: SafetyQuery) -> SafetyReport:
        """The monitor's events and the hand's ground truth since the last ask; `monitor`
        switches the monitor for the motions from now on."""
        if msg.monitor != "keep":
            self.safety.monitor_on = msg.monitor == "on"
        if msg.human_hand != "keep":
            self.safety.human_hand = msg.human_hand == "on"
        self._safety_logged = 0
        return self.safety.report()

    # --- motion loop -----------------------------------------------------------------------------

    def _run_motion(self, arm: ArmId, progress: Progress) -> TrajectoryDone:
        world = self.world
        sim0, wall0 = world.time_s, self._clock()
        log_hz, frame_hz = recording.motion_hz(), recording.camera_hz()
        next_send = wall0 + recording.FLUSH_TICK_S
        chunks = int(MAX_MOTION_S / (STEPS_PER_CHUNK * world.model.opt.timestep))
        for _ in range(chunks):
            if not world.busy(arm):
                break
            world.step(STEPS_PER_CHUNK)
            self.safety.tick()
            self.live.serve(world.render)
            t = world.time_s
            if t >= self._next_state_s:
                progress()
                self._next_state_s = t + 1.0 / ARM_STATE_RATE_HZ
            if self.rerun_enabled:
                next_send = self._record_motion(t, log_hz, frame_hz, next_send)
            if self.realtime > 0:
                ahead = (t - sim0) / self.realtime - (self._clock() - wall0)
                if ahead > 0:
                    self._sleep(ahead)
        if self.rerun_enabled:
            self._send_samples()
        stall = world.take_stall(arm)
        if stall is not None:
            progress()
            self._after_command()
            raise Refused("stalled", stall)
        done = world.take_done(arm)
        if done is None:
            world.reset_arms()
            raise Refused(
                "timeout",
                f"arm {arm}: motion did not finish within "
                f"{MAX_MOTION_S} s of sim time; arms reset to rest",
            )
        progress()
        self._after_command()
        return done

    def _record_motion(self, t: float, log_hz: float, frame_hz: float, next_send: float) -> float:
        """The arms and pieces at `log_hz`, camera frames at `frame_hz` (sim time), sent on
        during a slow (real-time) motion so that viewers stay live; the next send's wall time."""
        if log_hz > 0 and t >= self._next_log_s:
            self._log_arms()
            self._log_pieces()
            self._next_log_s = t + 1.0 / log_hz
            if self._clock() >= next_send:
                self._send_samples()
                next_send = self._clock() + recording.FLUSH_TICK_S
        if frame_hz > 0 and t >= self._next_frame_s:
            recording.set_sim_time(t)
            recording.log("camera/stream", recording.png(self.world.render()))
            self._next_frame_s = t + 1.0 / frame_hz
        return next_send

    def _log_safety(self) -> None:
        """The monitor's new events in the log and the last monitor frame's depth with its
        mask over it (red where something was in the way), in the monitor sensor's own frame
        (the recording's "workspace monitor" view), at their sim times."""
        if not self.rerun_enabled:
            return
        self._log_hand(self.world.time_s)
        for e in self.safety.events[self._safety_logged :]:
            recording.set_sim_time(e.t_s)
            extra = (
                "" if e.latency_s is None else f" {e.latency_s * 1000:.0f} ms after the first frame"
            )
            if e.least_distance_m is not None:
                extra += f", least hand-arm distance {e.least_distance_m * 1000:.0f} mm"
            recording.note("sim", f"safety: {e.kind}{extra}", level="WARN")
        self._safety_logged = len(self.safety.events)
        verdict, depth = self.safety.last_verdict, self.safety.last_depth
        if verdict is not None and verdict.changed.any():
            overlay = np.zeros((*verdict.changed.shape, 4), np.uint8)
            overlay[verdict.changed] = (255, 0, 0, 160)
            if depth is not None and depth.shape == verdict.changed.shape:
                recording.log("monitor/depth", rr.DepthImage(depth, meter=1.0))
            recording.log("monitor/mask", rr.Image(overlay))
        recording.set_sim_time(self.world.time_s)

    def _after_command(self) -> None:
        poses = PiecePoses(stamp_s=self.world.time_s, poses=tuple(self.world.piece_poses()))
        self.service.publish(keys.Routes.SIM_TRUTH, poses)
        if self.rerun_enabled:
            self._log_pieces()
            if self.world.time_s != self._arms_logged_s:
                self._log_arms()
            self._send_samples()
            recording.set_sim_time(self.world.time_s)

    # --- Rerun -----------------------------------------------------------------------------------

    def _log_static(self) -> None:
        rr.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_board()
        self._log_camera()
        _log_motion_series()
        if self._staunton:
            self._log_look_static()
            return
        self._log_piece_boxes()

    def _log_board(self) -> None:
        """The board's squares in the cell's colours, and its outline."""
        cell, geo = self.world.cell, self.world.geo
        half = geo.half_board_m
        centers, sizes, colors = [], [], []
        for fi, f in enumerate(g.FILES):
            for ri, r in enumerate(g.RANKS):
                x, y = geo.square_center(f + r)
                rgb = cell.board.dark_rgb if (fi + ri) % 2 == 0 else cell.board.light_rgb
                centers.append((x, y, -0.0005))
                sizes.append((geo.square_m / 2, geo.square_m / 2, 0.0005))
                colors.append(_rgb8(rgb))
        rr.log(
            "scene/board",
            rr.Boxes3D(centers=centers, half_sizes=sizes, colors=colors, fill_mode="solid"),
            static=True,
        )
        rr.log(
            "scene/board/frame",
            rr.LineStrips3D(
                [
                    [
                        (-half, -half, 0),
                        (half, -half, 0),
                        (half, half, 0),
                        (-half, half, 0),
                        (-half, -half, 0),
                    ]
                ]
            ),
            static=True,
        )

    def _log_piece_boxes(self) -> None:
        """Each piece as a box of its base and height, in its side's colour."""
        cell, geo = self.world.cell, self.world.geo
        for name in g.ALL_PIECES:
            color, kind = g.piece_color_type(name)
            spec = geo.pieces[kind]
            rgb = cell.pieces.white_rgb if color == "white" else cell.pieces.black_rgb
            rr.log(
                f"scene/pieces/{name}",
                rr.Boxes3D(
                    centers=[(0.0, 0.0, spec.height_m / 2)],
                    half_sizes=[
                        (spec.base_diameter_m / 2, spec.base_diameter_m / 2, spec.height_m / 2)
                    ],
                    colors=[_rgb8(rgb)],
                    fill_mode="solid",
                ),
                static=True,
            )

    def _log_camera(self) -> None:
        """The camera's frustum where the sim renders from (`scene/camera`: its pose, and a
        pinhole of its image size and field of view; MuJoCo's camera frame, like OpenGL's,
        has x right, y up and looks along -z)."""
        cam = self.world.camera
        pos, quat = sim_model.camera_pose(cam)
        w, x, y, z = quat
        rr.log(
            "scene/camera",
            rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=[x, y, z, w])),
            static=True,
        )
        rr.log(
            "scene/camera",
            rr.Pinhole(
                focal_length=cam.focal_px,
                width=cam.width_px,
                height=cam.height_px,
                camera_xyz=rr.ViewCoordinates.RUB,
                image_plane_distance=0.15,
            ),
            static=True,
        )

    def _log_look_static(self) -> None:
        """The Staunton look: each piece's mesh once (placed by its Transform3D) and the lights
        as labelled points (the camera is _log_camera's, whatever the look)."""
        look = self.world.look
        for name in g.ALL_PIECES:
            color, kind = g.piece_color_type(name)
            mesh = sim_look.merged_piece_mesh(look, kind, color)
            rr.log(
                f"scene/pieces/{name}",
                rr.Mesh3D(
                    vertex_positions=mesh.vertices,
                    triangle_indices=mesh.faces,
                    albedo_factor=[int(c * 255) for c in mesh.rgb],
                ),
                static=True,
            )
        for i, light in enumerate(look.lights):
            rr.log(
                f"scene/lights/light{i}",
                rr.Points3D(
                    [light.position_m],
                    radii=0.02,
                    colors=[(255, 230, 150)],
                    labels=[f"light {light.diffuse:.2f}" + (" shadows" if light.shadows else "")],
                ),
                static=True,
            )

    def _log_pieces(self) -> None:
        """Sample each piece that moved PIECE_LOG_M or more since it was last sampled (all of
        them the first time), for the next `_send_samples`."""
        t = self.world.time_s
        now = self.world.piece_positions_m()
        moved = ~(np.abs(now - self._pieces_logged).max(axis=1) < PIECE_LOG_M)
        quats = self.world.piece_quaternions() if self._staunton else None
        for i in np.flatnonzero(moved):
            self._piece_samples.setdefault(int(i), ([], []))
            times, xyz = self._piece_samples[int(i)]
            times.append(t)
            xyz.append(now[i])
            if quats is not None:
                self._piece_quats.setdefault(int(i), []).append(quats[i])
        self._pieces_logged[moved] = now[moved]

    def _log_human_step(self) -> None:
        """During a human's move by hand: the hand and the pieces at the recording's motion
        rate of sim time (the piece in the fingers moves with them)."""
        t = self.world.time_s
        hz = recording.motion_hz()
        if hz <= 0 or t < self._next_log_s:
            return
        self._log_hand(t)
        self._log_pieces()
        self._next_log_s = t + 1.0 / hz

    def _log_hand(self, t: float) -> None:
        """The hand (a spectator's, the early mover's or a human's making their move) as a
        thick line (forearm, palm, fingertips) while it is out, cleared when it is parked
        again."""
        hand = self.world.hand
        pos = hand.reach.position() if hand.reach is not None else None
        if pos is None:
            if self._hand_shown:
                recording.set_sim_time(t)
                recording.log("scene/hand", rr.Clear(recursive=False))
                self._hand_shown = False
            return
        assert hand.reach is not None
        c, s = math.cos(hand.reach.yaw_rad), math.sin(hand.reach.yaw_rad)
        back = HAND_LENGTH_M
        strip = [
            (pos[0] - c * back, pos[1] - s * back, pos[2] + 0.06),
            (pos[0] - c * 0.11, pos[1] - s * 0.11, pos[2] + 0.01),
            pos,
        ]
        recording.set_sim_time(t)
        recording.log("scene/hand", rr.LineStrips3D([strip], radii=0.025, colors=[(205, 158, 133)]))
        self._hand_shown = True

    def _log_arms(self) -> None:
        """Sample each arm whose pose or magnet changed since it was last sampled: links, tip,
        joints (shoulder, elbow rad; quill m) and the tip speed since the last sample."""
        t = self.world.time_s
        self._arms_logged_s = t
        self._log_hand(t)
        for arm, spec in self.world.geo.arms.items():
            s, e, u, x, y, z = self.world.arm_pose(arm)
            on = self.world.magnet_on(arm)
            pose = (s, e, u, float(on))
            last = self._last_tip.get(arm)
            if last is not None:
                ls, le, lu, lon = last[2]
                if (
                    abs(s - ls) < 1e-5
                    and abs(e - le) < 1e-5
                    and abs(u - lu) < 1e-5
                    and abs(pose[3] - lon) < 1e-5
                ):
                    continue
            ex, ey = kin.elbow_xy(spec, kin.Joints(s, e, u))
            zl = spec.link_height_m
            bx, by = spec.base_xy_m
            rows = self._arm_samples.setdefault(arm, _ArmSamples())
            rows.times_s.append(t)
            rows.strips.append([(bx, by, 0.0), (bx, by, zl), (ex, ey, zl), (x, y, zl), (x, y, z)])
            rows.tips.append((x, y, z))
            rows.magnet_on.append(on)
            rows.labels.append(self.world.holding(arm))
            rows.joints.append(pose[:3])
            if last is not None and t > last[0]:
                rows.speed_times_s.append(t)
                rows.speeds.append(math.dist((x, y, z), last[1]) / (t - last[0]))
            self._last_tip[arm] = (t, (x, y, z), pose)

    def _send_samples(self) -> None:
        """Send what `_log_arms` and `_log_pieces` sampled since the last send: one
        rr.send_columns an entity, each row at its sim time (the rows one rr.log a sample
        would make, at a fraction of the cost)."""
        for arm, rows in self._arm_samples.items():
            # As one (rows, 5, 3) array: a sixth of the cost of converting nested lists.
            recording.send_rows(
                f"scene/arm/{arm}/links",
                rows.times_s,
                rr.LineStrips3D.columns(
                    strips=np.array(rows.strips), radii=np.full(len(rows.strips), ARM_LINK_RADIUS_M)
                ),
            )
            recording.send_tips(arm, rows.times_s, rows.tips, rows.magnet_on, rows.labels)
            recording.send_series(
                f"motion/{arm}/joints/executed", np.array(rows.times_s), np.array(rows.joints)
            )
            recording.send_series(
                f"motion/{arm}/tip_speed/executed",
                np.array(rows.speed_times_s),
                np.array(rows.speeds),
            )
        for i, (times, xyz) in self._piece_samples.items():
            wxyz = self._piece_quats.get(i)
            pose = (
                rr.Transform3D.columns(
                    translation=np.array(xyz), quaternion=np.array(wxyz)[:, [1, 2, 3, 0]]
                )
                if wxyz
                else rr.Transform3D.columns(translation=np.array(xyz))
            )
            recording.send_rows(f"scene/pieces/{g.ALL_PIECES[i]}", times, pose)
        self._arm_samples = {}
        self._piece_samples = {}
        self._piece_quats = {}

    def _log_planned(self, traj: ArmTrajectory) -> None:
        """The trajectory's tip speed and joint angles at the sim times it will run."""
        step = max(1, round(1.0 / (PLANNED_LOG_HZ * max(traj.sample_period_s, 1e-6))))
        cols = field_array(
            traj.points, "t_s", "x_m", "y_m", "z_m", "shoulder_rad", "elbow_rad", "quill_m"
        )[::step]
        if len(cols) < 2:
            return
        t = cols[:, 0] + self.world.time_s
        speed = np.linalg.norm(np.diff(cols[:, 1:4], axis=0), axis=1) / np.maximum(np.diff(t), 1e-9)
        base = f"motion/{traj.arm}"
        recording.send_series(f"{base}/tip_speed/planned", t[1:], speed)
        recording.send_series(f"{base}/joints/planned", t, cols[:, 4:7])
