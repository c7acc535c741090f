"""The robot API: one interface for what stands behind the robot routes, and the one adapter
that serves it on the bus.

`Robot` is implemented by the MuJoCo sim (services.sim.adapter.SimRobot) and by a robot over
UDP (services.gateway.hardware.HardwareRobot). `RobotAdapter` owns what both share: the robot
routes (ready, image, teleport, reset; per arm trajectory, move_to, magnet), arm dispatch (a
message must name the arm whose key it came on), the reachability check of a point move, the
boot id, arm state publication and the refusal note in the recording.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Literal, Protocol

import numpy as np

from schemas import keys
from schemas.codec import Message
from schemas.messages import (
    ArmId,
    ArmState,
    ArmTrajectory,
    Empty,
    Image,
    MagnetCommand,
    MoveToPointCommand,
    OkReply,
    ReadyReply,
    ResetCommand,
    TeleportCommand,
    TrajectoryDone,
)
from services.common import bus, image_codec, recording
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.refusal import Refused

log = logging.getLogger("chessbot.robot")

Xyz = tuple[float, float, float]
Backend = Literal["sim", "hardware"]
Progress = Callable[[], None]
"""Called while a motion runs, whenever the arm states are worth publishing."""


class Robot(Protocol):
    """Two SCARA arms with magnets over a board, and a camera. Each call runs to completion
    (one command at a time) and raises Refused(code, message) naming what was wrong."""

    backend: Backend
    """ReadyReply.backend: a conductor asks ground truth only of the sim."""

    @property
    def stamp_s(self) -> float:
        """The robot's clock (s): sim time, or time since the gateway started."""
        ...

    def ready(self) -> bool:
        """Whether the robot accepts commands now."""
        ...

    def image(self) -> np.ndarray:
        """One camera frame: (rows, cols) gray or (rows, cols, 3) RGB, uint8."""
        ...

    def teleport(self, piece: str, space: str) -> str:
        """Move a piece by hand (a square, `off` or `reserve`); what was done, in words."""
        ...

    def reset(self, fen: str) -> str:
        """Set up a FEN position, arms at rest; what was done, in words."""
        ...

    def run_trajectory(self, traj: ArmTrajectory, progress: Progress) -> TrajectoryDone:
        """Follow a trajectory of `traj.arm` to its end."""
        ...

    def move_to(self, arm: ArmId, xyz: Xyz, progress: Progress) -> TrajectoryDone:
        """Straight move of the tip to a point the adapter checked is reachable."""
        ...

    def magnet(self, arm: ArmId, on: bool) -> str:
        """Switch a magnet; what happened, in words."""
        ...

    def arm_states(self) -> list[ArmState]:
        """The arms' states now (those that have one)."""
        ...


def check_reachable(geo: g.Geometry, arm: ArmId, xyz: Xyz) -> None:
    """Refused `below_board` or `unreachable` for a tip point the cell's arm cannot take."""
    if xyz[2] < 0:
        raise Refused("below_board", f"arm {arm}: z {xyz[2]:.4f} m is below the board surface")
    try:
        kin.inverse(geo.arms[arm], *xyz)
    except kin.Unreachable as exc:
        raise Refused("unreachable", str(exc)) from None


class RobotAdapter:
    """Serves a Robot's routes on a bus.Service (handlers run one at a time)."""

    def __init__(
        self,
        robot: Robot,
        service: bus.Service,
        *,
        geo: g.Geometry,
        on_fatal: Callable[[BaseException], None] | None = None,
    ):
        self.robot = robot
        self.geo = geo
        """The cell's geometry: move targets are checked against its arms."""
        self.service = service
        self.on_fatal = on_fatal
        """Set for a robot behind a link: called with a socket error (the link is gone, the
        process should end non-zero)."""
        self.boot_id = uuid.uuid4().hex
        """New at every start: a conductor that sees it change knows the board was lost (a
        UDP robot cannot tell its own restart; a gateway restart at least shows)."""
        s = service
        s.serve_route(keys.Routes.ROBOT_READY, self._guard(self.on_ready))
        s.serve_route(keys.Routes.ROBOT_IMAGE, self._guard(self.on_image))
        s.serve_route(keys.Routes.ROBOT_TELEPORT, self._guard(self.on_teleport))
        s.serve_route(keys.Routes.ROBOT_RESET, self._guard(self.on_reset))
        for arm in g.ARM_IDS:
            s.serve_route(
                keys.Routes.ARM_TRAJECTORY,
                self._guard(self._for_arm(arm, self.on_trajectory)),
                arm=arm,
            )
            s.serve_route(
                keys.Routes.ARM_MOVE_TO, self._guard(self._for_arm(arm, self.on_move_to)), arm=arm
            )
            s.serve_route(
                keys.Routes.ARM_MAGNET, self._guard(self._for_arm(arm, self.on_magnet)), arm=arm
            )

    def serve_route(self, route: keys.Routes, handler: Callable[[Any], Message]) -> None:
        """A backend's own route (sim faults, gateway statistics), guarded like the others."""
        self.service.serve_route(route, self._guard(handler))

    def _guard(self, handler: Callable[[Any], Message]) -> Callable[[Any], Message]:
        """Refusals into the recording's log; a broken link (OSError, with on_fatal set)
        ends the service."""

        def handle(msg: Any) -> Message:
            try:
                return handler(msg)
            except Refused as exc:
                log.warning("%s: refused: %s (%s)", self.service.name, exc.message, exc.code)
                recording.set_sim_time(self.robot.stamp_s)
                recording.note(
                    self.service.name, f"refused: {exc.message} ({exc.code})", level="WARN"
                )
                raise
            except OSError as exc:
                if self.on_fatal is None:
                    raise
                log.error("the link to the robot failed: %s; the service stops", exc)
                self.on_fatal(exc)
                raise Refused("link_failed", f"the link to the robot failed: {exc}") from None

        return handle

    @staticmethod
    def _for_arm(arm: ArmId, handler: Callable[[ArmId, Any], Message]) -> Callable[[Any], Message]:
        def handle(msg: Any) -> Message:
            if msg.arm != arm:
                raise Refused(
                    "arm_mismatch", f"message for arm {msg.arm!r} sent to arm {arm}'s key"
                )
            return handler(arm, msg)

        return handle

    # --- handlers --------------------------------------------------------------------------------

    def on_ready(self, _msg: Empty) -> ReadyReply:
        return ReadyReply(
            ready=self.robot.ready(),
            backend=self.robot.backend,
            stamp_s=self.robot.stamp_s,
            boot_id=self.boot_id,
        )

    def on_image(self, _msg: Empty) -> Image:
        pixels = self.robot.image()
        return image_codec.encode(pixels, self.robot.stamp_s)

    def on_teleport(self, msg: TeleportCommand) -> OkReply:
        detail = self.robot.teleport(msg.piece, msg.space)
        return OkReply(detail=detail, stamp_s=self.robot.stamp_s)

    def on_reset(self, msg: ResetCommand) -> OkReply:
        detail = self.robot.reset(msg.fen)
        return OkReply(detail=detail, stamp_s=self.robot.stamp_s)

    def on_trajectory(self, _arm: str, msg: ArmTrajectory) -> TrajectoryDone:
        done = self.robot.run_trajectory(msg, self.publish_states)
        return replace(done, boot_id=self.boot_id)

    def on_move_to(self, arm: ArmId, msg: MoveToPointCommand) -> TrajectoryDone:
        xyz = (msg.x_m, msg.y_m, msg.z_m)
        check_reachable(self.geo, arm, xyz)
        return replace(self.robot.move_to(arm, xyz, self.publish_states), boot_id=self.boot_id)

    def on_magnet(self, arm: ArmId, msg: MagnetCommand) -> OkReply:
        detail = self.robot.magnet(arm, msg.on)
        return OkReply(detail=detail, stamp_s=self.robot.stamp_s)

    # --- arm states ------------------------------------------------------------------------------

    def publish_states(self) -> None:
        """Publish the arms' states."""
        for state in self.robot.arm_states():
            self.service.publish(keys.Routes.ARM_STATE, state, arm=state.arm)

    def tick(self) -> None:
        """Idle-time work: arm states at a steady wall rate even when nothing moves."""
        self.publish_states()
