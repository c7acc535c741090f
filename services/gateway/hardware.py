"""Hardware gateway: takes the sim's place on the bus and drives a robot over the UDP protocol.

The robot routes are the sim's (ready, image, teleport, reset, trajectory, move_to, magnet;
arm states are published from the commanded poses); SIM_TRUTH is deliberately not served, since
real hardware has no ground truth and nothing in the game may depend on it.

One command at a time, each waiting for the robot's reply that it is done (the paper's
send_commands), in one of two dialects (docs/PROTOCOL.md):

- `tagged` (default): every command `<seq>#`-tagged (reliability.Link, at most once); a
  trajectory goes out as a timed plan (`s` chunks, then `g`: services.gateway.plan), so the
  planned timing, carrying limits and magnet dwell survive; a robot that answers `s` with
  `err,unknown_command` gets the Table 3 stream below instead, from then on.
- `paper`: Table 3 only, untagged (reliability.PaperLink); a trajectory becomes the `a`/`m`
  sequence of services.gateway.subsample, which the robot re-times with its own limits.

Reset becomes the `p` sequence of services.gateway.reset (on real hardware: a person sets the
board up, the robot acknowledges). A request that sends many commands (a reset: 69-89 of them)
can take far longer than the requester's bus timeout through a lossy link, so before each
command the gateway sends the requester a Progress bounding that command's exchange
(bus.Service.progress): the request's deadline follows the commands still being sent.

What goes to the robot is logged into the game's Rerun recording: each command's text, arm
targets as 3D points, every image fetched.
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rerun as rr

from schemas import keys
from schemas.messages import (
    ArmId,
    ArmState,
    ArmTrajectory,
    Dialect,
    Empty,
    GatewayStats,
    TrajectoryDone,
)
from services.common import bus, recording
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.cell import PAPER_CELL, CameraSpec
from services.common.pieces import PieceSetError
from services.common.refusal import Refused
from services.common.robot import Backend, Progress, RobotAdapter, Xyz, check_reachable
from services.gateway import plan as plans
from services.gateway import protocol as proto
from services.gateway.monitor import LinkMonitor
from services.gateway.reliability import Address, Link, LinkTimeout, PaperLink, short
from services.gateway.reset import reset_teleports
from services.gateway.subsample import TOLERANCE_M, MagnetStep, MoveStep, subsample
from services.gateway.udp import open_udp

log = logging.getLogger("chessbot.gateway.hardware")

COMMAND_DEADLINE_S = 10.0
"""Give up on r, i, p, m after this long without the tagged reply."""
MOVE_DEADLINE_S = 20.0
"""Give up on one `a` after this long, or on a `g` this long after its plan should have ended
(a real arm moves at its own pace; shorter than the conductor's patience with a trajectory,
30 s + 3 x its duration, so that the robot's silence is what the game reports)."""
SPLIT_EVERY = 100
"""Log where the link's time went every this many commands."""
COMMANDS_ENTITY = "log/gateway-hardware/commands"
"""Every command sent to the robot, as text, beside the gateway's own log lines."""


class UdpChannel:
    """A UDP socket bound to the local port, talking to one robot address; datagrams from any
    other address are ignored."""

    def __init__(self, robot: Address, local: Address):
        self.robot = (socket.gethostbyname(robot[0]), robot[1])
        self.sock = open_udp(local)
        self.received = 0

    def send(self, datagram: bytes) -> None:
        self.sock.sendto(datagram, self.robot)

    def receive(self, timeout_s: float) -> bytes | None:
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data, sender = self.sock.recvfrom(65535)
            except TimeoutError:
                return None
            if (sender[0], sender[1]) == self.robot:
                self.received += 1
                return bytes(data)

    def close(self) -> None:
        self.sock.close()


@dataclass
class _ArmPose:
    xyz: tuple[float, float, float] | None = None
    magnet_on: bool = False


class UdpRobot:
    """The robot behind a link, command by command; raises Refused naming the command
    and the reply."""

    def __init__(
        self,
        link: Link | PaperLink,
        *,
        move_deadline_s: float = MOVE_DEADLINE_S,
        command_deadline_s: float = COMMAND_DEADLINE_S,
        move_resend_s: float | None = None,
        plans_ok: bool | None = None,
        on_command: Callable[[proto.Command, float], None] | None = None,
    ):
        self.link = link
        self.dialect: Dialect = "paper" if isinstance(link, PaperLink) else "tagged"
        self.move_deadline_s = move_deadline_s
        self.command_deadline_s = command_deadline_s
        self.move_resend_s = move_resend_s
        """Resend an `a` or `g` after this long (None: the link's resend_s). An untagged copy
        of a move runs again, so in the paper dialect this should exceed the move's time."""
        self.plans_ok = self.dialect == "tagged" if plans_ok is None else plans_ok
        """Send trajectories as timed plans (False: as Table 3 `a`/`m` streams)."""
        self.on_command = on_command
        """Called with each command before it goes out, and the longest its exchange may
        take, s (for the recording, and the requester's Progress)."""
        self.arms = {a: _ArmPose() for a in g.ARM_IDS}
        self.hold_s = 0.0
        """Added to a `g`'s deadline: how long a halt may hold the plan (the monitor's hold
        timeout when it is on)."""
        self._next_plan = int(time.time() * 1000) % proto.MAX_PLAN_ID

    def _do(
        self, command: proto.Command, *, move: bool = False, deadline_s: float | None = None
    ) -> proto.Reply:
        text = proto.format_command(command)
        deadline_s = deadline_s or (self.move_deadline_s if move else self.command_deadline_s)
        if self.on_command is not None:
            self.on_command(command, self.link.longest_exchange_s(text, deadline_s))
        brief = short(text)
        try:
            reply = self.link.exchange(
                text, deadline_s=deadline_s, resend_s=self.move_resend_s if move else None
            )
        except LinkTimeout as exc:
            raise Refused("robot_timeout", f"robot: {exc}") from None
        if self.link.stats.commands % SPLIT_EVERY == 0:
            log.info("link: %s", self.link.stats.split())
        if reply.kind == "err":
            if reply.code == "tag_refused":
                raise Refused(
                    "tag_refused",
                    f"robot refused {brief!r} with "
                    f"'err,{reply.code}': it speaks only the paper dialect; "
                    "drive it with ?dialect=paper",
                )
            raise Refused(
                reply.code or "robot_error",
                f"robot refused {brief!r}: 'err,{reply.body.decode('ascii', 'replace')}'",
            )
        return reply

    def ready(self) -> bool:
        return self._do(proto.Ready()).kind == "ready"

    def image(self) -> bytes:
        reply = self._do(proto.GetImage())
        if reply.kind != "image":
            raise Refused("bad_reply", f"robot answered 'i' with {reply.kind!r}, not an image")
        return reply.body

    def teleport(self, piece: str, space: str) -> None:
        self._expect_ok(self._do(proto.Teleport(piece=piece, space=space)), "p")

    def move(self, arm: ArmId, xyz: tuple[float, float, float]) -> None:
        self._expect_ok(self._do(proto.MoveArm(arm, *xyz), move=True), "a")
        self.arms[arm].xyz = xyz

    def magnet(self, arm: ArmId, on: bool) -> None:
        self._expect_ok(self._do(proto.Magnet(arm, on)), "m")
        self.arms[arm].magnet_on = on

    def halt(self, on: bool) -> None:
        """`h,1` every arm stops where it is on its path; `h,0` they go on (tagged only)."""
        self._expect_ok(self._do(proto.Halt(on)), "h")

    def run_plan(self, arm: ArmId, traj: ArmTrajectory) -> bool:
        """Upload and run a trajectory as a timed plan; False (nothing moved) when the robot
        does not know `s`, which turns plans off for good."""
        plan = self._next_plan
        self._next_plan = (plan + 1) % proto.MAX_PLAN_ID
        parts = plans.chunks(arm, plan, traj)
        for chunk in parts:
            try:
                self._expect_ok(self._do(chunk), "s")
            except Refused as exc:
                if exc.code == "unknown_command" and chunk.index == 0:
                    log.warning(
                        "the robot does not know timed plans (%s); sending Table 3 "
                        "moves from now on",
                        exc.message,
                    )
                    self.plans_ok = False
                    return False
                raise
        self._expect_ok(
            self._do(
                proto.RunPlan(arm, plan),
                move=True,
                deadline_s=self.move_deadline_s + self.hold_s + traj.points[-1].t_s,
            ),
            "g",
        )
        end = traj.points[-1]
        self.arms[arm].xyz = (end.x_m, end.y_m, end.z_m)
        if traj.magnet_events:
            self.arms[arm].magnet_on = traj.magnet_events[-1].on
        return True

    @staticmethod
    def _expect_ok(reply: proto.Reply, what: str) -> None:
        if reply.kind != "ok":
            raise Refused("bad_reply", f"robot answered {what!r} with {reply.kind!r}, not ok")


def pixels(camera: CameraSpec, data: bytes) -> np.ndarray:
    """An image reply as an array of the camera's shape (rows, cols[, 3])."""
    shape = (camera.height_px, camera.width_px) + ((3,) if camera.color == "rgb" else ())
    return np.frombuffer(data, np.uint8).reshape(shape)


def serve(
    robot: UdpRobot,
    service: bus.Service,
    *,
    channel: UdpChannel | None = None,
    tolerance_m: float = TOLERANCE_M,
    clock: Callable[[], float] = time.monotonic,
    geo: g.Geometry = g.PAPER,
    camera: CameraSpec = PAPER_CELL.camera,
    on_fatal: Callable[[BaseException], None] | None = None,
    monitor: LinkMonitor | None = None,
) -> RobotAdapter:
    """The robot routes on `service` with a UdpRobot behind them, and the link statistics;
    `geo` and `camera` are the cell's (targets are checked against its arms; images have its
    camera's size and colour); `on_fatal` is called with a socket error (the link is
    gone)."""
    hardware = HardwareRobot(
        robot,
        service,
        channel=channel,
        tolerance_m=tolerance_m,
        clock=clock,
        geo=geo,
        camera=camera,
        monitor=monitor,
    )
    adapter = RobotAdapter(hardware, service, geo=geo, on_fatal=on_fatal)
    adapter.serve_route(keys.Routes.GATEWAY_HARDWARE_STATS, hardware.on_stats)
    if monitor is not None:
        adapter.serve_route(keys.Routes.GATEWAY_HARDWARE_SAFETY, lambda _q: monitor.report())
    return adapter


class HardwareRobot:
    """A UdpRobot as a Robot: requests checked here before anything is sent, trajectories as
    timed plans or `a`/`m` streams, arm states from the commanded poses."""

    backend: Backend = "hardware"

    def __init__(
        self,
        robot: UdpRobot,
        service: bus.Service,
        *,
        channel: UdpChannel | None = None,
        tolerance_m: float = TOLERANCE_M,
        clock: Callable[[], float] = time.monotonic,
        geo: g.Geometry = g.PAPER,
        camera: CameraSpec = PAPER_CELL.camera,
        monitor: LinkMonitor | None = None,
    ):
        self.robot = robot
        self.monitor = monitor
        """The workspace monitor (services/gateway/monitor.py), or None when it is off."""
        if monitor is not None:
            robot.hold_s = monitor.config.hold_timeout_s
        self.camera = camera
        """The cell's camera: the shape of the robot's images."""
        self.geo = geo
        """The cell's geometry: targets are checked against its arms."""
        self.service = service
        self.channel = channel
        self.tolerance_m = tolerance_m
        self._clock = clock
        self._t0 = clock()
        robot.on_command = self._on_command

    @property
    def stamp_s(self) -> float:
        """Gateway time since start: the hardware reports no clock of its own."""
        return self._clock() - self._t0

    def _on_command(self, command: proto.Command, longest_s: float) -> None:
        """Before each command: the requester is told it may take `longest_s` (a reset's
        sixty-odd commands through a lossy link outlast any fixed bus timeout), and the
        command goes into the recording."""
        text = proto.format_command(command)
        self.service.progress(longest_s, short(text))
        self._record_command(command, text)

    def _record_command(self, command: proto.Command, text: str) -> None:
        """Each command into the recording: its text in the gateway's log, the arm targets
        and plan setpoints as 3D points in the scene."""
        if not recording.enabled():
            return
        recording.set_sim_time(self.stamp_s)
        recording.log(
            COMMANDS_ENTITY,
            rr.TextLog(text if len(text) <= 120 else text[:117] + "...", level="DEBUG"),
        )
        if isinstance(command, proto.MoveArm):
            recording.log(
                f"scene/arm/{command.arm}/target",
                rr.Points3D([(command.x_m, command.y_m, command.z_m)], radii=0.004),
            )
        elif isinstance(command, proto.PlanChunk):
            recording.log(
                f"scene/arm/{command.arm}/setpoints",
                rr.Points3D([p[1:] for p in command.points], radii=0.002),
            )

    # --- Robot -----------------------------------------------------------------------------------

    def ready(self) -> bool:
        return self.robot.ready()

    def image(self) -> np.ndarray:
        return pixels(self.camera, self.robot.image())

    def teleport(self, piece: str, space: str) -> str:
        try:
            name = g.canonical_piece(piece)
        except ValueError as exc:
            raise Refused("unknown_piece", str(exc)) from None
        spaces = ("off",) if self.robot.dialect == "paper" else ("off", "reserve")
        if space not in spaces and not g.is_square(space):
            raise Refused(
                "unknown_space", f"unknown space {space!r}: want a1..h8 or {' or '.join(spaces)}"
            )
        self.robot.teleport(name, space)
        return f"{name} -> {space}"

    def reset(self, fen: str) -> str:
        """Magnets off, arms to rest, then the teleport sequence of services.gateway.reset."""
        try:
            plan = reset_teleports(fen, reserve_home=self.robot.dialect == "tagged")
        except PieceSetError as exc:
            raise Refused("reserve_exhausted", str(exc)) from None
        except ValueError as exc:
            raise Refused("invalid_fen", str(exc)) from None
        for arm in g.ARM_IDS:
            self.robot.magnet(arm, False)
            self.robot.move(arm, self.geo.arms[arm].rest_xyz_m)
        for arm in g.ARM_IDS:
            self._publish(arm)
        for piece, space in plan:
            self.robot.teleport(piece, space)
        placed = sum(1 for _, space in plan if space != "off")
        return f"{placed} pieces placed with {len(plan)} teleports"

    def run_trajectory(self, traj: ArmTrajectory, progress: Progress) -> TrajectoryDone:
        """A timed plan where the robot knows them; else subsample, check every target, then
        send the `a`/`m` stream one by one."""
        arm = traj.arm
        if not traj.points:
            raise Refused("bad_trajectory", "trajectory has no points")
        if self.robot.plans_ok:
            for p in traj.points:
                check_reachable(self.geo, arm, (p.x_m, p.y_m, p.z_m))
            start = self._clock()
            if self._watched_plan(arm, traj):
                self._log_tip(arm)
                progress()
                return self._done(arm, self._clock() - start)
        steps = subsample(traj, tolerance_m=self.tolerance_m)
        for step in steps:
            if isinstance(step, MoveStep):
                check_reachable(self.geo, arm, (step.x_m, step.y_m, step.z_m))
        start = self._clock()
        between = None if self.monitor is None else self.monitor.between(self._sweep(arm, traj))
        for step in steps:
            if between is not None:
                between()
            if isinstance(step, MoveStep):
                self.robot.move(arm, (step.x_m, step.y_m, step.z_m))
            else:
                assert isinstance(step, MagnetStep)
                self.robot.magnet(arm, step.on)
            self._log_tip(arm)
            progress()
        return self._done(arm, self._clock() - start)

    def _sweep(self, arm: ArmId, traj: ArmTrajectory) -> dict[ArmId, list[Xyz]]:
        """Where the arms go: the moving one along its points, the other where it was last
        sent (its rest pose before any command)."""
        other = next(a for a in self.geo.arms if a != arm)
        return {
            arm: [(p.x_m, p.y_m, p.z_m) for p in traj.points],
            other: [self.robot.arms[other].xyz or self.geo.arms[other].rest_xyz_m],
        }

    def _watched_plan(self, arm: ArmId, traj: ArmTrajectory) -> bool:
        """run_plan with the monitor watching (when it is on); a hold past its timeout is
        the monitor's one line, not the link's."""
        if self.monitor is None:
            return self.robot.run_plan(arm, traj)
        try:
            with self.monitor.watching(self._sweep(arm, traj)):
                return self.robot.run_plan(arm, traj)
        except Refused as exc:
            if self.monitor.timed_out is not None:
                raise Refused(
                    "workspace_occupied",
                    f"{self.monitor.timed_out}; the arms "
                    "stand where they stopped: clear the workspace and resume the "
                    "game (--resume)",
                ) from exc
            raise

    def move_to(self, arm: ArmId, xyz: Xyz, progress: Progress) -> TrajectoryDone:
        start = self._clock()
        self.robot.move(arm, xyz)
        self._log_tip(arm)
        progress()
        return self._done(arm, self._clock() - start)

    def magnet(self, arm: ArmId, on: bool) -> str:
        self.robot.magnet(arm, on)
        self._publish(arm)
        return f"magnet {arm} {'on' if on else 'off'}"

    def arm_states(self) -> list[ArmState]:
        """The commanded poses (hardware reports no joint feedback here)."""
        return [st for st in (self._arm_state(arm) for arm in g.ARM_IDS) if st is not None]

    # --- the gateway's own route -----------------------------------------------------------------

    def on_stats(self, _msg: Empty) -> GatewayStats:
        st = self.robot.link.stats
        return GatewayStats(
            role="hardware",
            datagrams_received=self.channel.received if self.channel else 0,
            commands_sent=st.commands,
            datagrams_sent=st.datagrams,
            resends=st.resends,
            stray_replies=st.stray_replies,
            timeouts=st.timeouts,
            dialect=self.robot.dialect,
            probes=st.probes,
        )

    # --- arm states ------------------------------------------------------------------------------

    def _done(self, arm: ArmId, duration_s: float) -> TrajectoryDone:
        x, y, z = self.robot.arms[arm].xyz or (0.0, 0.0, 0.0)
        return TrajectoryDone(
            arm=arm,
            duration_s=duration_s,
            stamp_s=self.stamp_s,
            final_x_m=x,
            final_y_m=y,
            final_z_m=z,
        )

    def _arm_state(self, arm: ArmId) -> ArmState | None:
        pose = self.robot.arms[arm]
        if pose.xyz is None:
            return None
        j = kin.inverse(self.geo.arms[arm], *pose.xyz)
        return ArmState(
            arm=arm,
            stamp_s=self.stamp_s,
            x_m=pose.xyz[0],
            y_m=pose.xyz[1],
            z_m=pose.xyz[2],
            shoulder_rad=j.shoulder_rad,
            elbow_rad=j.elbow_rad,
            quill_m=j.quill_m,
            magnet_on=pose.magnet_on,
            holding=None,
            busy=False,
        )

    def _log_tip(self, arm: ArmId) -> None:
        pose = self.robot.arms[arm]
        if pose.xyz is None:
            return
        recording.set_sim_time(self.stamp_s)
        recording.log_tip(arm, pose.xyz, magnet_on=pose.magnet_on)

    def _publish(self, arm: ArmId) -> None:
        """One arm's state at once (a command outside a motion: reset, magnet)."""
        state = self._arm_state(arm)
        if state is not None:
            self.service.publish(keys.Routes.ARM_STATE, state, arm=arm)
        self._log_tip(arm)
