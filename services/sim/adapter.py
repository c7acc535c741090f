"""The sim on the bus: robot routes -> World calls, arm state publication, Rerun logging.

Handlers run one at a time on the service thread (bus.Service), so a motion blocks the other
routes until it is acknowledged: the robot does one thing at a time, like the paper's. While a
motion runs, arm states are published at ARM_STATE_RATE_HZ of sim time and the loop is paced to
`realtime` (0: as fast as possible, 1: wall clock).
"""

from __future__ import annotations

import base64
import logging
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np
import rerun as rr

from schemas import keys
from schemas.messages import (
    ArmTrajectory,
    Empty,
    FaultCommand,
    Image,
    MagnetCommand,
    MoveToPointCommand,
    OkReply,
    PiecePoses,
    ReadyReply,
    ResetCommand,
    TeleportCommand,
    TrajectoryDone,
)
from services.common import bus, recording
from services.common import geometry as g
from services.common import kinematics as kin
from services.sim import model as sim_model
from services.sim import motion
from services.sim.world import SimError, World

log = logging.getLogger("chessbot.sim")

ARM_STATE_RATE_HZ = 20.0
"""Arm state publications (and arm logging) per second of sim time while moving."""
STEPS_PER_CHUNK = 5
"""Physics steps between pacing checks (10 ms of sim time)."""
MAX_MOTION_S = 300.0
"""A motion that runs longer than this (sim time) is aborted: every loop is bounded."""


def _refuse(exc: SimError) -> bus.RequestRefused:
    return bus.RequestRefused(exc.code, exc.message)


class SimAdapter:
    """Serves a World on a bus.Service; logs to Rerun when `rerun_enabled`."""

    def __init__(self, world: World, service: bus.Service, *, realtime: float = 0.0,
                 rerun_enabled: bool = False,
                 sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic):
        self.world = world
        self.service = service
        self.realtime = realtime
        self.rerun_enabled = rerun_enabled
        self._sleep = sleep
        self._clock = clock
        self._next_state_s = 0.0
        self.boot_id = uuid.uuid4().hex
        """New at every start: a conductor that sees it change knows the board was lost."""
        self._arms_logged_s = -1.0
        s = service
        s.serve_route(keys.Routes.ROBOT_READY, self.on_ready)
        s.serve_route(keys.Routes.ROBOT_IMAGE, self.on_image)
        s.serve_route(keys.Routes.ROBOT_TELEPORT, self.on_teleport)
        s.serve_route(keys.Routes.ROBOT_RESET, self.on_reset)
        s.serve_route(keys.Routes.SIM_TRUTH, self.on_truth)
        s.serve_route(keys.Routes.SIM_FAULT, self.on_fault)
        for arm in g.ARMS:
            s.serve_route(keys.Routes.ARM_TRAJECTORY, self._for_arm(arm, self.on_trajectory),
                          arm=arm)
            s.serve_route(keys.Routes.ARM_MOVE_TO, self._for_arm(arm, self.on_move_to), arm=arm)
            s.serve_route(keys.Routes.ARM_MAGNET, self._for_arm(arm, self.on_magnet), arm=arm)
        if rerun_enabled:
            self._log_static()
            self._log_pieces()
            self._log_arms()

    @staticmethod
    def _for_arm(arm: str, handler: Callable[[str, Any], Any]) -> Callable[[Any], Any]:
        def handle(msg: Any) -> Any:
            if msg.arm != arm:
                raise bus.RequestRefused("arm_mismatch",
                                         f"message for arm {msg.arm!r} sent to arm {arm}'s key")
            return handler(arm, msg)
        return handle

    # --- handlers --------------------------------------------------------------------------------

    def on_ready(self, _msg: Empty) -> ReadyReply:
        """`ready?`: always ready between commands (commands run one at a time)."""
        return ReadyReply(ready=True, backend="sim", stamp_s=self.world.time_s,
                          boot_id=self.boot_id)

    def on_image(self, _msg: Empty) -> Image:
        """One camera frame at the current sim time."""
        img = self.world.render()
        stamp = self.world.time_s
        if self.rerun_enabled:
            recording.set_sim_time(stamp)
            rr.log("robot/image", rr.Image(img))
        h, w = img.shape[:2]
        return Image(width_px=w, height_px=h, encoding="rgb8" if img.ndim == 3 else "mono8",
                     stamp_s=stamp, data_b64=base64.b64encode(np.ascontiguousarray(img).tobytes())
                     .decode("ascii"))

    def on_teleport(self, msg: TeleportCommand) -> OkReply:
        """Move a piece by hand: a square, or `off` (the capturing arm's next tray slot)."""
        try:
            where = self.world.teleport(msg.piece, msg.space)
        except SimError as exc:
            raise _refuse(exc) from None
        self._after_command()
        return OkReply(detail=f"{g.canonical_piece(msg.piece)} -> {where}",
                       stamp_s=self.world.time_s)

    def on_reset(self, msg: ResetCommand) -> OkReply:
        """Set up a FEN position (start set, then reserve; the rest off the board)."""
        try:
            placed = self.world.reset(msg.fen)
        except SimError as exc:
            raise _refuse(exc) from None
        self._after_command()
        return OkReply(detail=f"{len(placed)} pieces placed", stamp_s=self.world.time_s)

    def on_truth(self, _msg: Empty) -> PiecePoses:
        """Ground truth of every piece (reports and tests only)."""
        return PiecePoses(stamp_s=self.world.time_s, poses=tuple(self.world.piece_poses()))

    def on_fault(self, msg: FaultCommand) -> OkReply:
        """Inject a physical fault (sim only; the hardware gateway has no such route)."""
        w = self.world
        try:
            if msg.fault == "nudge":
                detail = w.nudge(msg.piece, msg.dx_m, msg.dy_m)
            elif msg.fault == "drop_next_carry":
                detail = w.drop_next_carry(msg.arm, msg.drop_after_s)
            elif msg.fault == "place_between":
                detail = w.place_between(msg.piece, msg.x_m, msg.y_m)
            elif msg.fault == "jam":
                if msg.arm is None:
                    raise SimError("bad_fault", "jam needs an arm")
                detail = w.jam(msg.arm)
            else:
                detail = w.clear_faults()
        except SimError as exc:
            raise _refuse(exc) from None
        log.warning("fault injected: %s", detail)
        self._after_command()
        return OkReply(detail=detail, stamp_s=w.time_s)

    def on_trajectory(self, arm: str, msg: ArmTrajectory) -> TrajectoryDone:
        """Follow a trajectory; reply when it is done and settled."""
        try:
            self.world.start_trajectory(msg)
        except SimError as exc:
            raise _refuse(exc) from None
        return self._run_motion(arm)

    def on_move_to(self, arm: str, msg: MoveToPointCommand) -> TrajectoryDone:
        """Straight jerk-limited move of the tip to a point."""
        spec = g.ARMS[arm]
        target = (msg.x_m, msg.y_m, msg.z_m)
        if msg.z_m < 0:
            raise bus.RequestRefused("below_board",
                                     f"arm {arm}: z {msg.z_m:.4f} m is below the board surface")
        try:
            kin.inverse(spec, *target)
            traj = motion.move_to_point_trajectory(arm, self.world.tip_xyz(arm), target)
            self.world.start_trajectory(traj)
        except kin.Unreachable as exc:
            raise bus.RequestRefused("unreachable", str(exc)) from None
        except SimError as exc:
            raise _refuse(exc) from None
        return self._run_motion(arm)

    def on_magnet(self, arm: str, msg: MagnetCommand) -> OkReply:
        """Switch a magnet; on grips the piece directly under the tip, if any."""
        piece = self.world.set_magnet(arm, msg.on)
        self._after_command()
        state = "on" if msg.on else "off"
        return OkReply(detail=f"magnet {arm} {state}" + (f": {piece}" if piece else ""),
                       stamp_s=self.world.time_s)

    # --- motion loop -----------------------------------------------------------------------------

    def _run_motion(self, arm: str) -> TrajectoryDone:
        world = self.world
        sim0, wall0 = world.time_s, self._clock()
        chunks = int(MAX_MOTION_S / (STEPS_PER_CHUNK * world.model.opt.timestep))
        for _ in range(chunks):
            if not world.busy(arm):
                break
            world.step(STEPS_PER_CHUNK)
            if world.time_s >= self._next_state_s:
                self.publish_states()
                self._next_state_s = world.time_s + 1.0 / ARM_STATE_RATE_HZ
            if self.realtime > 0:
                ahead = (world.time_s - sim0) / self.realtime - (self._clock() - wall0)
                if ahead > 0:
                    self._sleep(ahead)
        stall = world.take_stall(arm)
        if stall is not None:
            self.publish_states()
            self._after_command()
            raise bus.RequestRefused("stalled", stall)
        done = world.take_done(arm)
        if done is None:
            world.reset_arms()
            raise bus.RequestRefused("timeout", f"arm {arm}: motion did not finish within "
                                     f"{MAX_MOTION_S} s of sim time; arms reset to rest")
        self.publish_states()
        self._after_command()
        return done

    def publish_states(self) -> None:
        """Publish both arms' states (and log them)."""
        for arm in g.ARMS:
            self.service.publish(keys.Routes.ARM_STATE, self.world.arm_state(arm), arm=arm)
        if self.rerun_enabled and self.world.time_s != self._arms_logged_s:
            self._log_arms()  # idle ticks repeat the same sim time: log once

    def tick(self) -> None:
        """Idle-time work: arm states at a steady wall rate even when nothing moves."""
        self.publish_states()

    def _after_command(self) -> None:
        poses = PiecePoses(stamp_s=self.world.time_s, poses=tuple(self.world.piece_poses()))
        self.service.publish(keys.Routes.SIM_TRUTH, poses)
        if self.rerun_enabled:
            self._log_pieces()
            self._log_arms()

    # --- Rerun -----------------------------------------------------------------------------------

    def _log_static(self) -> None:
        half = 4 * g.SQUARE_M
        centers, sizes, colors = [], [], []
        for fi, f in enumerate(g.FILES):
            for ri, r in enumerate(g.RANKS):
                x, y = g.square_center(f + r)
                v = sim_model.DARK_SQUARE_GRAY if (fi + ri) % 2 == 0 else (
                    sim_model.LIGHT_SQUARE_GRAY)
                centers.append((x, y, -0.0005))
                sizes.append((g.SQUARE_M / 2, g.SQUARE_M / 2, 0.0005))
                colors.append((int(v * 255),) * 3)
        rr.log("robot/board", rr.Boxes3D(centers=centers, half_sizes=sizes, colors=colors,
                                         fill_mode="solid"), static=True)
        rr.log("robot/board/frame", rr.LineStrips3D(
            [[(-half, -half, 0), (half, -half, 0), (half, half, 0), (-half, half, 0),
              (-half, -half, 0)]]), static=True)

    def _log_pieces(self) -> None:
        recording.set_sim_time(self.world.time_s)
        centers, sizes, colors, labels = [], [], [], []
        for p in self.world.piece_poses():
            color, kind = g.piece_color_type(p.piece)
            spec = g.PIECES[kind]
            centers.append((p.x_m, p.y_m, p.z_m + spec.height_m / 2))
            sizes.append((spec.base_diameter_m / 2, spec.base_diameter_m / 2, spec.height_m / 2))
            v = int(sim_model.piece_gray(color) * 255)
            colors.append((v, v, v))
            labels.append(p.piece)
        rr.log("sim/truth/pieces", rr.Boxes3D(centers=centers, half_sizes=sizes, colors=colors,
                                              labels=labels))

    def _log_arms(self) -> None:
        self._arms_logged_s = self.world.time_s
        recording.set_sim_time(self.world.time_s)
        for arm, spec in g.ARMS.items():
            j = self.world.joints(arm)
            ex, ey = kin.elbow_xy(spec, j)
            x, y, z = self.world.tip_xyz(arm)
            zl = spec.link_height_m
            bx, by = spec.base_xy_m
            strip = [(bx, by, 0.0), (bx, by, zl), (ex, ey, zl), (x, y, zl), (x, y, z)]
            rr.log(f"robot/arm/{arm}/links", rr.LineStrips3D([strip], radii=0.006))
            on = self.world.magnet_on(arm)
            rr.log(f"robot/arm/{arm}/magnet", rr.Points3D(
                [(x, y, z)], radii=0.01, colors=[(220, 30, 30) if on else (90, 90, 90)],
                labels=[self.world.holding(arm) or ("on" if on else "off")]))
