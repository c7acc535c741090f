"""The workspace monitor in the sim: the cell's monitor sensor (`[monitor]`: a wide depth
camera of its own, by default at the vision camera's position) read at `frame_hz` of sim
time while an arm moves, the arms masked out from their measured poses,
the verdicts turned into every trajectory's clock rate (services/sim/monitor.py); and the
spectator's hand, its reaches and their ground truth (services/sim/hand.py).

The monitor decides from the images and the arms' own joint readings only. The hand's
contacts and distances are the sim's ground truth: they go into the SafetyReport for
reports and the bench, never into a decision.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from schemas.codec import field_array
from schemas.messages import ArmId, ArmTrajectory, SafetyEvent, SafetyReport
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.refusal import Refused
from services.sim import model as sim_model
from services.sim.hand import ARM_STILL_RAD_S, KEEPOUT_M, early_reach_for, reach_for
from services.sim.monitor import (
    Capsule,
    DepthPinhole,
    Guard,
    MonitorConfig,
    SceneWatch,
    Verdict,
    capsule_mask,
    clustered,
    least_separation_m,
    protective_separation_m,
    slow_rate_accel_limit,
    speed_factor,
)
from services.sim.world import World

Xyz = tuple[float, float, float]

ARM_HALF_WIDTH_M = 0.02
"""Half the width of an arm part seen from above, for the separation: a link (3 cm wide) or
the quill with a carried piece's foot (up to 4 cm across)."""


def arm_capsules(world: World, cam: sim_model.CameraConfig, margin_px: float) -> list[Capsule]:
    """Every arm's parts as image capsules of camera `cam` from its measured joints: both
    links at their top face, the quill from the tip (or the carried piece's foot) up to its
    top. A radius is scaled at the nearer end's depth (any pose, not only from above)."""
    out: list[Capsule] = []
    t = sim_model.LINK_THICKNESS_M
    spec = cam.spec

    def capsule(a: Xyz, b: Xyz, radius_m: float) -> Capsule:
        c0, r0, d0 = spec.project(a)
        c1, r1, d1 = spec.project(b)
        near = max(min(d0, d1), 1e-3)
        return ((c0, r0), (c1, r1), radius_m * spec.focal_px / near + margin_px)

    for arm, arm_spec in world.geo.arms.items():
        s, e, u, x, y, z = world.arm_pose(arm)
        zl = arm_spec.link_height_m
        bx, by = arm_spec.base_xy_m
        ex, ey = kin.elbow_xy(arm_spec, kin.Joints(s, e, u))
        top = zl + 2 * t
        out.append(capsule((bx, by, zl + t), (ex, ey, zl + t), t / 2))
        out.append(capsule((ex, ey, top), (x, y, top), t / 2))
        held = world.holding(arm)
        foot, radius = z, max(sim_model.MAGNET_RADIUS_M, 0.006)
        if held is not None:
            kind = g.piece_color_type(held)[1]
            foot = z - world.geo.pieces[kind].height_m
            radius = max(radius, world.geo.pieces[kind].base_diameter_m / 2)
        quill_top = z + zl + t + sim_model.QUILL_ABOVE_LINK_M
        out.append(capsule((x, y, foot), (x, y, quill_top), radius))
    return out


def monitor_camera(world: World, config: MonitorConfig) -> sim_model.CameraConfig:
    """The monitor's own sensor (the cell's `[monitor]`), at the config's size if it sets one:
    not the vision camera, whose view ends at the board's edge."""
    m = world.cell.monitor
    cam = sim_model.CameraConfig.from_cell(m.pinhole)
    return dataclasses.replace(
        cam,
        width_px=config.width_px or m.width_px,
        height_px=config.height_px or m.height_px,
        noise_std=0.0,
        lighting_jitter=0.0,
    )


class WorkspaceSafety:
    """The monitor, the hand and their figures for one World. The motion loop calls
    `begin_motion`, then `tick` every few physics steps, then `end_motion`."""

    def __init__(
        self,
        world: World,
        config: MonitorConfig | None = None,
        *,
        monitor_on: bool = False,
        seed: int = 0,
    ):
        self.world = world
        self.config = config or MonitorConfig()
        self.monitor_on = monitor_on
        self.human_hand = False
        """Teleports are made by a person's hand (World.move_by_hand)."""
        self._rng = np.random.default_rng([seed, 23])
        self.cam = monitor_camera(world, self.config)
        """The monitor's stream: its own depth sensor (pose, field of view, size)."""
        spec = self.cam.spec
        self.pinhole = DepthPinhole(spec.position_m, spec.axes(), spec.focal_px)
        self._renderer: mujoco.Renderer | None = None
        self._intrusion: tuple[str, float, float] | None = None
        self._early_side: str | None = None
        """The armed reach is the early mover's, from this colour's arm's side."""
        self._camera_loss: tuple[float, float] | None = None
        self._early_move: tuple[str, str, float] | None = None
        """The next trajectory's early mover who moves a piece: piece, square, delay."""
        self._loss_window: tuple[float, float] | None = None
        self.guard: Guard | None = None
        self.watch: SceneWatch | None = None
        self._next_frame_s = 0.0
        self.events: list[SafetyEvent] = []
        self.frames = 0
        self._reach_least = math.inf
        self._reach_open = False
        self.reach_least_m: list[float] = []
        """Each finished reach's least hand-arm distance (ground truth, capped at 0.5 m)."""
        self._halt_wanted = False
        """A halt command holds the arms (set from the halt route's thread: a plain bool,
        read by the motion loop between physics chunks)."""
        self.last_verdict: Verdict | None = None
        """The last frame's reading (for the recording: the monitor's mask)."""
        self.last_depth: np.ndarray | None = None

    # --- commands --------------------------------------------------------------------------------

    def arm_intrusion(
        self, square: str, delay_s: float, dwell_s: float = 0.0, *, early_side: str | None = None
    ) -> str:
        """The next trajectory gets a spectator's reach toward `square`, `delay_s` in;
        `dwell_s` > 0: the hand stays that long (0: drawn). `early_side` (w or b): the early
        mover's reach instead, from that colour's side of the board."""
        if early_side is not None and early_side not in g.ARM_IDS:
            raise Refused(
                "bad_fault", f"early_hand: arm {early_side!r}: want w or b (the human's side)"
            )
        if square not in {f + r for f in g.FILES for r in g.RANKS}:
            raise Refused("bad_fault", f"intrusion: {square!r} is not a square (a1..h8)")
        if not (delay_s >= 0 and math.isfinite(delay_s)):
            raise Refused("bad_fault", f"intrusion: delay_s {delay_s} must be >= 0")
        if not (dwell_s >= 0 and math.isfinite(dwell_s)):
            raise Refused("bad_fault", f"intrusion: duration_s {dwell_s} must be >= 0")
        self._intrusion = (square, delay_s, dwell_s)
        self._early_side = early_side
        who = "a hand" if early_side is None else "the human's hand (early)"
        return f"{who} reaches toward {square} {delay_s:.2f} s into the next trajectory"

    def arm_early_move(self, piece: str, square: str, delay_s: float) -> str:
        """The next trajectory gets the early mover who moves a piece: `delay_s` in, a
        person's hand carries `piece` to `square`, before the robot has finished."""
        if square not in {f + r for f in g.FILES for r in g.RANKS}:
            raise Refused("bad_fault", f"early_move: {square!r} is not a square (a1..h8)")
        if not (delay_s >= 0 and math.isfinite(delay_s)):
            raise Refused("bad_fault", f"early_move: delay_s {delay_s} must be >= 0")
        if piece not in g.ALL_PIECES:
            raise Refused("bad_fault", f"early_move: {piece!r} is not a piece name")
        self._early_move = (piece, square, delay_s)
        return (
            f"the human's hand moves {piece} to {square} {delay_s:.2f} s into the next "
            "trajectory, before the robot has finished"
        )

    def arm_camera_loss(self, delay_s: float, duration_s: float) -> str:
        """The next trajectory's monitor frames stop for `duration_s`, `delay_s` in."""
        if not (delay_s >= 0 and duration_s > 0 and math.isfinite(delay_s + duration_s)):
            raise Refused(
                "bad_fault",
                f"camera_loss: delay_s {delay_s} must be >= 0 and duration_s {duration_s} > 0",
            )
        self._camera_loss = (delay_s, duration_s)
        return f"the camera stops {delay_s:.2f} s into the next trajectory for {duration_s} s"

    def command_halt(self, halt: bool) -> str:
        """A halt command (UDP `h`; any thread): the arms stop at the next physics chunk and
        stand, a motion begun meanwhile included, until it is lifted."""
        self._halt_wanted = halt
        return "halt: every arm stops and stands" if halt else "halt lifted: the arms go on"

    def clear(self) -> None:
        """Forget armed intrusions and camera losses."""
        self._intrusion = None
        self._camera_loss = None
        self._early_move = None

    # --- the motion loop -------------------------------------------------------------------------

    def begin_motion(self) -> None:
        """A trajectory starts now: schedule its armed reach, start watching."""
        w = self.world
        t0 = w.time_s
        if self._intrusion is not None:
            square, delay, dwell = self._intrusion
            self._intrusion = None
            moving = next((a for a in g.ARM_IDS if w.busy(a)), "w")
            reach = (
                reach_for(square, t0 + delay, self._rng, moving)
                if self._early_side is None
                else early_reach_for(
                    square, t0 + delay, self._rng, -1.0 if self._early_side == "w" else 1.0
                )
            )
            if dwell > 0:
                reach.dwell_s = dwell
            w.hand.start(reach)
            self._reach_least = math.inf
            self._reach_open = True
        if self._early_move is not None:
            piece, square, delay = self._early_move
            self._early_move = None
            w.start_carry(piece, square, t0 + delay)
            self._reach_least = math.inf
            self._reach_open = True
        self._loss_window = None
        if self._camera_loss is not None:
            delay, duration = self._camera_loss
            self._camera_loss = None
            self._loss_window = (t0 + delay, t0 + delay + duration)
        if not self.monitor_on:
            w.motion_rate = None
            self.guard = None
            self._apply_halt(t0, standing=True)
            return
        self.guard = Guard(self._slip_safe_config())
        self.guard.start(t0)
        self.watch = SceneWatch(self.config, self.pinhole)
        w.motion_rate = self.guard.rate
        self._apply_halt(t0, standing=True)
        self._next_frame_s = t0
        self.tick()

    def tick(self) -> None:
        """Between physics chunks: a monitor frame when one is due, the hand's distance."""
        w = self.world
        t = w.time_s
        if w.hand.reach is not None and w.hand.active():
            d = w.hand.distance_m(w.model, w.data)
            self._reach_least = min(self._reach_least, d)
            # The person's own eyes (not the monitor's): a hand stops short of an arm that
            # stands in its way, while the other arm moves too (it brushed past white's arm at
            # rest, 15-18 mm, reaching for rank 1 during black's moves).
            w.hand.blocked = d < KEEPOUT_M and any(
                self._arm_still(a) for a in w.hand.arms_within(w.model, w.data, KEEPOUT_M)
            )
        elif self._reach_open and w.hand.reach is None:
            self._attach_least()
        self._apply_halt(t)
        guard = self.guard
        if guard is None or not self.monitor_on or t < self._next_frame_s - 1e-9:
            return
        # On the frame clock, not from the tick that read it: 15 frames a sim second on
        # average whatever the physics chunk.
        self._next_frame_s = max(
            self._next_frame_s + self.config.period_s, t + 0.5 * self.config.period_s
        )
        lost = self._loss_window is not None and self._loss_window[0] <= t < self._loss_window[1]
        if lost:
            guard.no_frame(t)
            return
        depth = self._depth()
        self.frames += 1
        mask = capsule_mask(depth.shape, arm_capsules(w, self.cam, self.config.arm_margin_px))
        assert self.watch is not None
        verdict = self.watch.check(depth, mask)
        self.last_verdict, self.last_depth = verdict, depth
        speed, separation = self._speed_for(t, guard, depth, verdict)
        guard.frame(
            t,
            verdict.intrusion,
            touches_arm=verdict.touches_arm,
            speed=speed,
            separation_m=separation,
        )
        if guard.timed_out:
            raise Refused(
                "workspace_occupied",
                f"{guard.timed_out}; the arms stand where "
                "they stopped: clear the workspace and resume the game (--resume)",
            )

    def _speed_for(
        self, t_s: float, guard: Guard, depth: np.ndarray, verdict: Verdict
    ) -> tuple[float | None, float | None]:
        """Speed and separation monitoring: the speed factor for this frame's intrusion from
        its separation to the moving arms' path ahead (None, None: no intrusion, monitoring
        off, or already halted: a halt holds until the workspace is clear)."""
        if not (verdict.intrusion and self.config.separation) or guard.halted:
            return None, None
        rows, cols = np.nonzero(clustered(verdict.changed))
        points = self.pinhole.board_points(
            depth.shape, np.stack([rows, cols], axis=1), depth[rows, cols]
        )
        segments = self._path_segments()
        separation = least_separation_m(
            points[:, :2], segments, np.full(len(segments), ARM_HALF_WIDTH_M)
        )
        protective = protective_separation_m(self.config, guard.rate(t_s))
        return speed_factor(separation, protective, self.config), separation

    def _path_segments(self) -> np.ndarray:
        """Both links of every moving arm at poses along its next `path_horizon_s` of
        trajectory, as horizontal segments (k, 2, 2)."""
        out = []
        for arm, spec in self.world.geo.arms.items():
            ahead = self.world.path_ahead(arm, self.config.path_horizon_s)
            if ahead is None:
                continue
            q = ahead[0]
            a1 = spec.base_yaw_rad + q[:, 0]
            a2 = a1 + q[:, 1]
            base = np.broadcast_to(np.asarray(spec.base_xy_m, float), (len(q), 2))
            elbow = base + spec.upper_link_m * np.stack([np.cos(a1), np.sin(a1)], axis=1)
            tip = elbow + spec.fore_link_m * np.stack([np.cos(a2), np.sin(a2)], axis=1)
            out.append(np.stack([base, elbow], axis=1))
            out.append(np.stack([elbow, tip], axis=1))
        return np.concatenate(out) if out else np.zeros((0, 2, 2))

    def _slip_safe_config(self) -> MonitorConfig:
        """The monitor's config with the slow-down's ramp limited for the running
        trajectories (their peak tip speed and acceleration) and the magnet's slip limit."""
        limit = self.config.slow_rate_accel
        for arm in g.ARM_IDS:
            ahead = self.world.path_ahead(arm, 0.0, 1)
            if ahead is not None:
                speed, accel = _tip_peaks(ahead[1])
                limit = min(
                    limit,
                    slow_rate_accel_limit(self.world.slip_accel_m_s2, accel, speed, self.config),
                )
        return dataclasses.replace(self.config, slow_rate_accel=limit)

    def _apply_halt(self, t_s: float, *, standing: bool = False) -> None:
        """The halt command's state into the guard (one is made for it when the monitor is
        off: the same controlled stop, no frames read)."""
        guard = self.guard
        if guard is None:
            if not self._halt_wanted:
                return
            guard = self.guard = Guard(self.config)
            guard.start(t_s)
            self.world.motion_rate = guard.rate
        guard.command(t_s, self._halt_wanted, standing=standing)

    def end_motion(self) -> None:
        """The trajectory is done (or refused): the hand finishes its reach while the arms
        stand (time passes for the spectator too), the events are kept for the report."""
        w = self.world
        if self.guard is not None:
            self.events.extend(self.guard.events)
        w.motion_rate = None
        self.guard = None
        reach = w.hand.reach
        if reach is not None:
            if reach.phase == "wait":
                w.hand.stop()  # the motion ended before the hand came
                w.hand.carried = None
                w.hand.place(w.data, w.time_s, 0.0)
                self._reach_open = False
            else:
                while w.hand.reach is not None:
                    w.step(5)
                    self.tick()
                w.hand.carried = None
        if self._reach_open:
            self._attach_least()
        mujoco.mj_forward(w.model, w.data)

    def _attach_least(self) -> None:
        self._reach_open = False
        least = min(self._reach_least, 0.5)
        self.reach_least_m.append(least)
        # The reach's intrusion event: still the guard's while the motion runs, ours after.
        for events in ([self.guard.events] if self.guard is not None else []) + [self.events]:
            for i in range(len(events) - 1, -1, -1):
                if events[i].kind == "intrusion":
                    events[i] = dataclasses.replace(events[i], least_distance_m=least)
                    return

    def _arm_still(self, arm: ArmId) -> bool:
        d = self.world.data
        return float(np.abs(d.qvel[self.world.arm_dofs(arm)]).max()) < ARM_STILL_RAD_S

    def _depth(self) -> np.ndarray:
        """One frame of the monitor's stream: depth (m along its axis) from its own sensor."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(
                self.world.model, self.cam.height_px, self.cam.width_px
            )
            self._renderer.enable_depth_rendering()
        self._renderer.update_scene(self.world.data, sim_model.MONITOR_CAMERA)
        depth: np.ndarray = self._renderer.render()
        return depth

    def report(self) -> SafetyReport:
        """Events and ground truth since the last report (then forgotten)."""
        w = self.world
        least = w.hand.least_m if math.isfinite(w.hand.least_m) else None
        out = SafetyReport(
            stamp_s=w.time_s,
            monitor_on=self.monitor_on,
            events=tuple(self.events),
            hand_contacts=w.hand.contacts,
            least_distance_m=least,
            monitor_frames=self.frames,
            reach_least_m=tuple(self.reach_least_m),
        )
        self.events = []
        self.frames = 0
        w.hand.contacts = 0
        w.hand.least_m = math.inf
        self.reach_least_m = []
        return out

    def close(self) -> None:
        """Free the monitor's renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _tip_peaks(traj: ArmTrajectory) -> tuple[float, float]:
    """A trajectory's peak horizontal tip speed (m/s) and acceleration (m/s^2)."""
    cols = field_array(traj.points, "t_s", "x_m", "y_m")
    if len(cols) < 3:
        return 0.0, 0.0
    t = cols[:, 0]
    v = np.gradient(cols[:, 1:], t, axis=0)
    a = np.gradient(v, t, axis=0)
    return float(np.linalg.norm(v, axis=1).max()), float(np.linalg.norm(a, axis=1).max())
