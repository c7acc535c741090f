"""The workspace monitor's pure core: is anything in the workspace that is neither the
expected scene nor the arms, and what the arms do about it (issue 23). No MuJoCo, no bus;
time is passed in.

`SceneWatch` compares each monitor frame (a small depth stream of the cell's monitor sensor,
`[monitor]` in the cell file: wider than the vision camera, so that it sees the board, trays,
reserve and a margin around them; in metres along its optical axis) with the expected scene,
the arms masked out from their known poses. The expected scene is the first frame of a
motion; what changes under an arm (a piece lifted, put down) becomes expected once the arm has
moved on, since only the arm was there. Anything that comes nearer the sensor than the expected
scene by `near_m` over `min_pixels` pixels is an intrusion.

`Guard` turns the verdicts into the motion's clock rate: a controlled stop on the first frame
that shows an intrusion within the protective separation of the moving arms' path (or when
frames stop coming: a robot must not move blind), a hold while it lasts, a resume once the
workspace has been clear for `clear_s`. Farther from the path than that, the arms slow down
instead (speed and separation monitoring, ISO/TS 15066: `protective_separation_m`,
`speed_factor`), on gentler ramps that keep a carried piece on the magnet. The stop and the
resume are ruckig profiles of the trajectory's clock rate, jerk- and acceleration-limited, so
every arm slows along its planned (checked) path, keeps its piece on the magnet and comes
back up to speed from where it stopped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from schemas.messages import SafetyEvent, SafetyEventKind

Capsule = tuple[tuple[float, float], tuple[float, float], float]
"""Two image points (col, row) and a radius, pixels."""


@dataclass(frozen=True)
class MonitorConfig:
    """What the monitor reads and how it decides."""

    frame_hz: float = 15.0
    """Monitor frames per second of sim time while an arm moves."""
    width_px: int | None = None
    """The monitor's stream size (None: the cell's `[monitor]` size)."""
    height_px: int | None = None
    near_m: float = 0.02
    """A pixel this much nearer the camera than expected has something in the way."""
    min_pixels: int = 3
    """An intrusion covers at least this many such pixels."""
    arm_margin_px: float = 1.5
    """Added around every projected arm part (the pose is known; its image is not exact)."""
    touch_m: float = 0.065
    """An intrusion this close (at the board) to the arms' mask may reach under an arm's image
    by the next frame: a hand at 1 m/s travels 6.7 cm a frame at 15 frames a second."""
    clear_s: float = 0.5
    """The workspace must be clear this long before the arms resume."""
    hold_timeout_s: float = 60.0
    """A hand in the workspace longer than this ends the motion (the game stops resumably)."""
    hidden_s: float = 3.0
    """An intrusion last seen touching an arm's image that stays unseen this long is taken to
    have gone (then the clear time starts): a hand wholly under an arm's links cannot be
    seen from above."""
    settle_s: float = 1.0
    """A change wholly inside the view (touching none of its edges: a person's hand comes on
    an arm that crosses them) that stays still this long is a thing put down (a piece moved
    by hand), not a person: it becomes part of the expected scene. Only a thing no higher
    than `settle_height_m` over the board settles (a hand hovering over it never does)."""
    settle_height_m: float = 0.11
    """The tallest thing put down that may settle: a king (9.6 cm) with room."""
    stale_periods: float = 2.5
    """No frame for this many frame periods while an arm moves: the camera is lost."""
    stop_rate_accel: float = 20.0
    """Clock-rate acceleration of a stop or resume (1/s^2): full speed to standstill in about
    0.08 s with `stop_rate_jerk`."""
    stop_rate_jerk: float = 600.0
    """Clock-rate jerk of a stop or resume (1/s^3)."""
    separation: bool = True
    """Speed and separation monitoring: an intrusion farther from the moving arms' path than
    the protective separation slows them (`speed_factor`) rather than halting them."""
    hand_speed_m_s: float = 1.6
    """The hand's approach speed in the protective separation (ISO 13855's 1.6 m/s for a hand
    or arm: the camera cannot tell how fast the next frame's hand will come)."""
    separation_margin_m: float = 0.03
    """Added to the protective separation: how far a hand reaches beyond what the frame shows
    of it (about two pixels at the board) plus the arm's width beyond its centre line."""
    slow_band_m: float = 0.15
    """Beyond the protective separation the speed rises linearly to full over this distance."""
    min_speed: float = 0.25
    """The slowest speed short of a halt (clock rate), at the protective separation."""
    path_horizon_s: float = 1.0
    """How far ahead along the trajectory (its own clock) the moving arms' path counts."""
    slow_rate_accel: float = 2.0
    """Clock-rate acceleration of a slow-down or speed-up (1/s^2): at most 0.84 m/s^2 more
    sideways at the carrying speed limit (0.42 m/s), well inside the magnet's slip limit
    with the plan's own 1.41 (`slow_rate_accel_limit` lowers it for a weaker magnet)."""
    slow_rate_jerk: float = 20.0
    """Clock-rate jerk of a slow-down or speed-up (1/s^3)."""

    @property
    def period_s(self) -> float:
        """Sim seconds between monitor frames."""
        return 1.0 / self.frame_hz


TOUCH_PX = 8
"""`touch_m` in pixels when the sensor's pose is not known (64 pixels over the paper's
52 cm view)."""

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class DepthPinhole:
    """The monitor sensor's pose and focal length: what puts a depth pixel back into the
    board frame (its own, not the vision camera's)."""

    position_m: Vec3
    axes: tuple[Vec3, Vec3, Vec3]
    """Right, up, back (MuJoCo's camera axes) in the board frame."""
    focal_px: float

    def board_points(
        self, shape: tuple[int, int], pixels: np.ndarray, depth_m: np.ndarray
    ) -> np.ndarray:
        """Board-frame points (n, 3) of pixels (n, 2: row, col) at their depths."""
        return pixels_to_board(self.position_m, self.axes, self.focal_px, shape, pixels, depth_m)

    def pixels_for(self, metres: float) -> int:
        """A distance on the board, at the view's centre, in whole pixels (at least 1)."""
        back = np.asarray(self.axes[2], float)
        range_m = float(np.dot(np.asarray(self.position_m, float), back))
        return max(1, math.ceil(metres * self.focal_px / max(range_m, 1e-6) - 1e-9))


def _dilate(mask: np.ndarray, px: int) -> np.ndarray:
    """The mask grown by px pixels (a square neighbourhood)."""
    out = mask.copy()
    for _ in range(px):
        grown = out.copy()
        grown[1:, :] |= out[:-1, :]
        grown[:-1, :] |= out[1:, :]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out


def clustered(changed: np.ndarray) -> np.ndarray:
    """The changed pixels that have a changed 8-neighbour: a hand is a blob, while a lone
    pixel is an edge that flickers (a piece settling a fraction of a millimetre on a pixel's
    boundary). All of them when none has a neighbour (nothing is left out unseen)."""
    padded = np.pad(changed, 1)
    rows, cols = changed.shape
    neighbours = np.zeros(changed.shape, np.int8)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                neighbours += padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols]
    out: np.ndarray = changed & (neighbours > 0)
    return out if out.any() else changed


def capsule_mask(shape: tuple[int, int], capsules: Sequence[Capsule]) -> np.ndarray:
    """Pixels (rows, cols) whose centre lies within a capsule's radius of its segment."""
    rows, cols = shape
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    mask = np.zeros(shape, bool)
    for (c0, r0), (c1, r1), radius in capsules:
        dc, dr = c1 - c0, r1 - r0
        length2 = dc * dc + dr * dr
        u = (
            np.zeros(shape)
            if length2 < 1e-12
            else np.clip(((cc - c0) * dc + (rr - r0) * dr) / length2, 0.0, 1.0)
        )
        mask |= (cc - (c0 + u * dc)) ** 2 + (rr - (r0 + u * dr)) ** 2 <= radius * radius
    return mask


@dataclass
class Verdict:
    """One frame's reading."""

    intrusion: bool
    changed: np.ndarray
    """Pixels with something nearer than expected, outside the arms (the monitor's mask)."""
    pixels: int
    touches_arm: bool = False
    """Some of them border the arms' mask: what is there may go on under an arm, unseen."""
    settled: int = 0
    """Pixels of a still thing put down that became expected with this frame."""


class SceneWatch:
    """The expected scene and the intrusion decision, frame by frame."""

    def __init__(self, config: MonitorConfig, pinhole: DepthPinhole | None = None):
        self.config = config
        self.pinhole = pinhole
        """The sensor's pose (depth -> height over the board); None: nothing settles."""
        self.touch_px = TOUCH_PX if pinhole is None else pinhole.pixels_for(config.touch_m)
        self.expected: np.ndarray | None = None
        self._masked: np.ndarray | None = None
        self._pending: np.ndarray | None = None
        """Pixels the arm left while an intrusion was seen: ignored until the workspace is
        clear, then taken as expected."""
        self._still: tuple[np.ndarray, np.ndarray, int] | None = None
        """A change inside the view: its pixels, their depth, frames it has stood still."""

    def start(self, depth_m: np.ndarray, arm_mask: np.ndarray) -> None:
        """A motion begins: this frame is the expected scene (under the arms: unknown)."""
        self.expected = depth_m.astype(np.float32).copy()
        self._masked = arm_mask.copy()
        self._pending = np.zeros_like(arm_mask)

    def check(self, depth_m: np.ndarray, arm_mask: np.ndarray) -> Verdict:
        """Compare a frame with the expected scene, the arms masked out."""
        if self.expected is None or self._masked is None or self._pending is None:
            self.start(depth_m, arm_mask)
        assert self.expected is not None and self._masked is not None
        assert self._pending is not None
        frame = depth_m.astype(np.float32)
        changed = (self.expected - frame > self.config.near_m) & ~arm_mask & ~self._masked
        changed &= ~self._pending
        pixels = int(np.count_nonzero(changed))
        intrusion = pixels >= self.config.min_pixels
        settled = 0
        if intrusion and self._settles(changed, frame):
            self.expected[changed] = frame[changed]
            settled, intrusion, pixels = pixels, False, 0
            changed = np.zeros_like(changed)
        near = _dilate(arm_mask, self.touch_px)
        touches = intrusion and bool((changed & near).any())
        left = self._masked & ~arm_mask
        if intrusion:
            self._pending |= left
        else:
            settle = left | self._pending
            self.expected[settle] = frame[settle]
            self._pending[:] = False
        self._masked = arm_mask.copy()
        return Verdict(
            intrusion=intrusion,
            changed=changed,
            pixels=pixels,
            touches_arm=touches,
            settled=settled,
        )

    def _height_m(self, changed: np.ndarray, depth: np.ndarray) -> float:
        """The highest of the changed pixels over the board (the sensor's own pose)."""
        assert self.pinhole is not None
        points = self.pinhole.board_points(changed.shape, np.argwhere(changed), depth)
        return float(points[:, 2].max())

    def _settles(self, changed: np.ndarray, frame: np.ndarray) -> bool:
        """A change that touches no edge of the view and has stood still (the same pixels,
        their depth within 5 mm) for `settle_s` of frames: a thing put down."""
        edge = changed[0].any() or changed[-1].any() or changed[:, 0].any() or changed[:, -1].any()
        depth = frame[changed]
        if (
            edge
            or self.pinhole is None
            or self._height_m(changed, depth) > self.config.settle_height_m
        ):
            self._still = None
            return False
        still = self._still
        if (
            still is not None
            and np.array_equal(still[0], changed)
            and bool((np.abs(still[1] - depth) < 0.005).all())
        ):
            self._still = (changed, depth, still[2] + 1)
        else:
            self._still = (changed.copy(), depth, 1)
        if self._still[2] >= math.ceil(self.config.settle_s * self.config.frame_hz):
            self._still = None
            return True
        return False


def _rate_profile(
    rate: float, accel: float, target: float, config: MonitorConfig, *, gentle: bool = False
) -> Trajectory:
    """Ruckig: the clock rate from (rate, accel) to `target` at zero acceleration; `gentle`:
    a slow-down's limits, not a stop's."""
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = [0.0]
    inp.current_velocity = [rate]
    inp.current_acceleration = [accel]
    inp.target_velocity = [target]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [2.0]
    inp.max_acceleration = [config.slow_rate_accel if gentle else config.stop_rate_accel]
    inp.max_jerk = [config.slow_rate_jerk if gentle else config.stop_rate_jerk]
    traj = Trajectory(1)
    result = Ruckig(1).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise RuntimeError(f"ruckig could not time the clock rate: {result}")
    return traj


@dataclass
class _Ramp:
    start_s: float
    traj: Trajectory
    target: float


@dataclass
class Guard:
    """Halt, hold and resume from the monitor's verdicts; `rate(t)` is every trajectory's
    clock rate at sim time t. Events (intrusion, halt, resume, camera_loss, timeout) are
    appended to `events` as they happen."""

    config: MonitorConfig
    events: list[SafetyEvent] = field(default_factory=list)
    _ramp: _Ramp | None = None
    _held_rate: float = 1.0
    _seen_since_s: float | None = None
    """First frame of the intrusion (or loss) now going on; None: the workspace is clear."""
    _clear_since_s: float | None = None
    _last_frame_s: float | None = None
    _halted: bool = False
    _hidden: bool = False
    """The intrusion's last sight touched an arm's image."""
    _hidden_since_s: float | None = None
    _stopped_logged: bool = True
    timed_out: str | None = None
    """Set when a hand stayed longer than hold_timeout_s: the one-line reason."""
    commanded: bool = False
    """Halted by a halt command from outside (UDP `h,1`: the hardware gateway's monitor)
    until it is lifted; the monitor's own clear frames do not resume the arms meanwhile."""
    _slowed: bool = False
    """Slowed for an intrusion beyond the protective separation (not halted)."""
    _target: float = 1.0
    """The speed the arms are ramped to while slowed."""
    _halt_from_s: float | None = None
    """The frame that called for the halt now going on (the latency's start)."""

    def rate(self, t_s: float) -> float:
        """The clock rate at t (1: as planned, 0: standing)."""
        ramp = self._ramp
        if ramp is None:
            return self._held_rate
        tau = t_s - ramp.start_s
        if tau >= ramp.traj.duration:
            self._held_rate = ramp.target
            self._ramp = None
            if ramp.target == 0.0 and not self._stopped_logged:
                self._stopped_logged = True
                first = self._halt_from_s if self._halt_from_s is not None else ramp.start_s
                self.events.append(SafetyEvent(kind="stopped", t_s=t_s, latency_s=t_s - first))
            return ramp.target
        _, v, _ = ramp.traj.at_time(tau)
        return min(max(float(v[0]), 0.0), 1.0)

    def _accel(self, t_s: float) -> float:
        ramp = self._ramp
        if ramp is None or t_s - ramp.start_s >= ramp.traj.duration:
            return 0.0
        _, _, a = ramp.traj.at_time(t_s - ramp.start_s)
        return float(a[0])

    def _ramp_to(self, t_s: float, target: float, *, gentle: bool = False) -> None:
        rate, accel = self.rate(t_s), self._accel(t_s)
        if abs(rate - target) < 1e-9 and abs(accel) < 1e-9:
            self._ramp, self._held_rate = None, target
            return
        self._ramp = _Ramp(
            t_s, _rate_profile(rate, accel, target, self.config, gentle=gentle), target
        )

    def start(self, t_s: float) -> None:
        """A motion begins: frames are due from now."""
        self._last_frame_s = t_s

    def frame(
        self,
        t_s: float,
        intrusion: bool,
        *,
        what: SafetyEventKind = "intrusion",
        touches_arm: bool = False,
        speed: float | None = None,
        separation_m: float | None = None,
    ) -> None:
        """A monitor frame at t: something in the workspace, or clear. An intrusion last
        seen touching an arm's image and then gone may be under the arm: it must be seen
        away from the arms (or leave the view from there) before the clear time starts.
        `speed` (speed and separation monitoring): the speed factor for the intrusion,
        `separation_m` from the moving arms' path; above 0 it slows the arms instead of
        halting them (None or 0: halt)."""
        self._last_frame_s = t_s
        if intrusion:
            self._hidden = touches_arm
            self._hidden_since_s = None
        elif self._hidden and self._halted:
            if self._hidden_since_s is None:
                self._hidden_since_s = t_s
            if t_s - self._hidden_since_s < self.config.hidden_s:
                self._clear_since_s = None
                return
            self._hidden = False
        if intrusion:
            self._seen(t_s, what, speed, separation_m)
        else:
            self._clear(t_s)

    def _seen(
        self,
        t_s: float,
        what: SafetyEventKind,
        speed: float | None = None,
        separation_m: float | None = None,
    ) -> None:
        """Something in the workspace: slow down for it while it is far enough from the
        path, else halt; give up once it has stayed too long."""
        self._clear_since_s = None
        if self._seen_since_s is None:
            self._seen_since_s = t_s
            self.events.append(SafetyEvent(kind=what, t_s=t_s))
        if not self._halted and speed is not None and speed > 0.0:
            if self._slowed or speed < 1.0:
                self._slow(t_s, min(speed, 1.0), separation_m)
        elif not self._halted:
            self._halt(t_s, separation_m)
        elif t_s - self._seen_since_s > self.config.hold_timeout_s and not self.timed_out:
            self.timed_out = (
                f"the workspace stayed occupied for more than "
                f"{self.config.hold_timeout_s:.0f} s of sim time "
                f"(since t={self._seen_since_s:.2f} s)"
            )
            self.events.append(SafetyEvent(kind="timeout", t_s=t_s))

    def _clear(self, t_s: float) -> None:
        """Nothing seen: resume once it has been clear for the clear time."""
        if self._clear_since_s is None:
            self._clear_since_s = t_s
        if (
            self._halted
            and not self.commanded
            and t_s - self._clear_since_s >= self.config.clear_s - 1e-9
        ):
            self._halted = False
            self._seen_since_s = None
            self.events.append(SafetyEvent(kind="resume", t_s=t_s))
            self._ramp_to(t_s, 1.0)
        elif self._slowed and t_s - self._clear_since_s >= self.config.clear_s - 1e-9:
            self._slowed, self._target, self._seen_since_s = False, 1.0, None
            self.events.append(SafetyEvent(kind="full_speed", t_s=t_s))
            self._ramp_to(t_s, 1.0, gentle=True)
        elif not self._halted and not self._slowed:
            self._seen_since_s = None

    def _slow(self, t_s: float, speed: float, separation_m: float | None) -> None:
        """Slow the arms to `speed` (or speed them up toward it) on the gentle ramps; the
        episode's slow event keeps the lowest speed and the least separation."""
        if not self._slowed:
            self._slowed = True
            self.events.append(
                SafetyEvent(kind="slow", t_s=t_s, speed_factor=speed, separation_m=separation_m)
            )
        else:
            i = max(k for k, e in enumerate(self.events) if e.kind == "slow")
            old = self.events[i]
            least = (
                separation_m
                if old.separation_m is None or separation_m is None
                else min(old.separation_m, separation_m)
            )
            self.events[i] = SafetyEvent(
                kind="slow",
                t_s=old.t_s,
                separation_m=least,
                speed_factor=min(old.speed_factor or 1.0, speed),
            )
        if abs(speed - self._target) > 0.02:
            self._target = speed
            self._ramp_to(t_s, speed, gentle=True)

    def command(self, t_s: float, halt: bool, *, standing: bool = False) -> None:
        """A halt command at t (True) or its lifting (False). Lifted, the arms go on unless
        the monitor's own intrusion still holds them. `standing`: the motion begins under the
        halt, so the arms stand from its start rather than braking."""
        if halt == self.commanded:
            return
        self.commanded = halt
        if halt and not self._halted:
            self._halt(t_s)
            if standing:
                self._ramp, self._held_rate = None, 0.0
        elif not halt and self._halted and self._seen_since_s is None:
            self._halted = False
            self.events.append(SafetyEvent(kind="resume", t_s=t_s))
            self._ramp_to(t_s, 1.0)

    def no_frame(self, t_s: float) -> None:
        """The camera delivered nothing at t: after `stale_periods` frame periods without a
        frame, the arms halt as for an intrusion."""
        last = self._last_frame_s if self._last_frame_s is not None else t_s
        if t_s - last >= self.config.stale_periods * self.config.period_s - 1e-9:
            self._clear_since_s = None
            if self._seen_since_s is None:
                self._seen_since_s = t_s
                self.events.append(SafetyEvent(kind="camera_loss", t_s=t_s))
            if not self._halted:
                self._halt(t_s)

    def _halt(self, t_s: float, separation_m: float | None = None) -> None:
        """A controlled stop from whatever speed now; the latency counts from the first frame
        of the intrusion, or from this one when the arms were slowed for it before."""
        self._halted = True
        self._stopped_logged = False
        first = self._seen_since_s if self._seen_since_s is not None else t_s
        if self._slowed:
            first = t_s
        self._slowed, self._target, self._halt_from_s = False, 1.0, first
        self.events.append(
            SafetyEvent(kind="halt", t_s=t_s, latency_s=t_s - first, separation_m=separation_m)
        )
        self._ramp_to(t_s, 0.0)

    @property
    def slowed(self) -> bool:
        """Slowed for an intrusion beyond the protective separation (not halted)."""
        return self._slowed

    @property
    def halted(self) -> bool:
        """Stopping or standing because of an intrusion or a lost camera."""
        return self._halted

    @property
    def moving_at_full_speed(self) -> bool:
        """Nothing slowed: rate 1 and no ramp."""
        return self._ramp is None and self._held_rate == 1.0 and not self._halted


def stop_distance_bound(config: MonitorConfig) -> float:
    """Clock seconds the trajectory runs on during a stop from full speed (how far along its
    path an arm goes after the halt)."""
    traj = _rate_profile(1.0, 0.0, 0.0, config)
    p, _, _ = traj.at_time(traj.duration)
    return float(p[0]) if math.isfinite(p[0]) else math.inf


# --- speed and separation monitoring (ISO/TS 15066) -----------------------------------------------


def stop_time_s(rate: float, config: MonitorConfig) -> float:
    """Sim seconds a controlled stop from clock rate `rate` takes."""
    if rate <= 0.0:
        return 0.0
    return float(_rate_profile(rate, 0.0, 0.0, config).duration)


def protective_separation_m(config: MonitorConfig, rate: float) -> float:
    """ISO/TS 15066's protective separation for a hand, S_p = v_h (T_r + T_s) + C: the hand's
    approach speed over the reaction time (up to one frame period unseen) and the stop from
    the arms' present speed, plus the intrusion margin. The arms' own travel meanwhile is in
    the path the separation is measured to (`path_horizon_s` of it ahead)."""
    t_r = config.period_s
    return config.hand_speed_m_s * (t_r + stop_time_s(rate, config)) + config.separation_margin_m


def speed_factor(separation_m: float, protective_m: float, config: MonitorConfig) -> float:
    """The arms' speed (clock rate) for an intrusion `separation_m` from their path: 0 (halt)
    within the protective separation, `min_speed` at it, rising linearly to 1 at
    `slow_band_m` beyond it."""
    if not separation_m > protective_m:
        return 0.0
    u = (separation_m - protective_m) / config.slow_band_m
    if u >= 1.0:
        return 1.0
    return config.min_speed + (1.0 - config.min_speed) * u


def slow_rate_accel_limit(
    slip_accel_m_s2: float,
    plan_accel_m_s2: float,
    plan_speed_m_s: float,
    config: MonitorConfig,
    margin: float = 1.25,
) -> float:
    """The slow-down's clock-rate acceleration that keeps a carried piece on the magnet: time
    scaling adds rate' x the plan's speed to its own acceleration (at a rate <= 1, which only
    lowers the plan's part), and the sum with `margin` stays under the slip limit. The
    configured limit, or lower."""
    if not math.isfinite(slip_accel_m_s2) or plan_speed_m_s <= 0.0:
        return config.slow_rate_accel
    room = slip_accel_m_s2 / margin - plan_accel_m_s2
    return max(min(config.slow_rate_accel, room / plan_speed_m_s), 0.1)


def least_separation_m(
    points_xy: np.ndarray, segments_xy: np.ndarray, radii_m: np.ndarray
) -> float:
    """Least horizontal distance between points (n, 2) and capsules: segments (k, 2, 2) with
    radii (k,); inf with no points or no segments (nothing moves)."""
    if len(points_xy) == 0 or len(segments_xy) == 0:
        return math.inf
    a, b = segments_xy[:, 0, :], segments_xy[:, 1, :]
    ab = b - a
    length2 = np.maximum((ab * ab).sum(axis=1), 1e-12)
    rel = points_xy[:, None, :] - a[None, :, :]
    u = np.clip((rel * ab[None]).sum(axis=2) / length2[None], 0.0, 1.0)
    nearest = a[None] + u[..., None] * ab[None]
    dist = np.linalg.norm(points_xy[:, None, :] - nearest, axis=2) - radii_m[None]
    return float(max(dist.min(), 0.0))


def pixels_to_board(
    position_m: tuple[float, float, float],
    axes: tuple[tuple[float, float, float], ...],
    focal_px: float,
    size_px: tuple[int, int],
    pixels: np.ndarray,
    depth_m: np.ndarray,
) -> np.ndarray:
    """Board-frame points (n, 3) of pixels (n, 2: row, col) at their depth (m along the
    optical axis, as MuJoCo's depth stream gives it): the pinhole's projection undone."""
    right, up, back = (np.asarray(v, float) for v in axes)
    rows, cols = size_px
    c = (pixels[:, 1] + 0.5 - cols / 2.0) / focal_px
    r = (rows / 2.0 - (pixels[:, 0] + 0.5)) / focal_px
    d = depth_m[:, None]
    out: np.ndarray = np.asarray(position_m, float)[None] + d * (
        c[:, None] * right[None] + r[:, None] * up[None] - back[None]
    )
    return out
