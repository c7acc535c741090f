"""The MuJoCo world: pieces, arms, magnets, camera. No bus, no Rerun; randomness seeded.

Everything that changes the world validates first and raises Refused (code, message) without
changing anything when a command is wrong. Motions run in simulated time: `start_trajectory`
loads a setpoint stream into an arm's executor, `step()` advances physics, and the caller (the
adapter, or a test) paces and publishes.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace

os.environ.setdefault("MUJOCO_GL", "egl")  # headless: before MuJoCo picks a GL backend

import mujoco
import numpy as np

from schemas.codec import field_array
from schemas.messages import (
    ArmId,
    ArmState,
    ArmTrajectory,
    PiecePose,
    TrajectoryDone,
    TrajectoryPoint,
)
from services.common import cell as cellfile
from services.common import geometry as g
from services.common import kinematics as kin
from services.common import pieces
from services.common.gray import luma
from services.common.physical_moves import tray_space
from services.common.refusal import Refused
from services.sim import look as sim_look
from services.sim import model as sim_model
from services.sim.bake import ShadowBake
from services.sim.hand import HUMAN_SCATTER_M, Carry, HandBody, carry_for

SETTLE_S = 0.02
"""The last setpoint (the arm's rest pose, off the board) is held this long before a
trajectory counts as done: the tip is then within 0.07 mm of it after a planned move (the
next trajectory's start may be START_TOLERANCE_RAD off, and pieces were put down long before,
so placement does not depend on it)."""
MAGNET_CAPTURE_GAP_M = 0.004
"""The magnet grips a piece whose axis passes within the cell's magnet.grip_radius_m of the
tip and whose top is within this of the tip, above or below (touching)."""
START_TOLERANCE_RAD = 0.03
"""A trajectory's first point may differ this much from the arm's joints (and 5 mm quill)."""
START_TOLERANCE_M = 0.005
"""Quill tolerance for a trajectory's first point."""
FK_TOLERANCE_M = 0.001
"""A trajectory point's Cartesian setpoint must match FK of its joints this closely."""
VELOCITY_TOLERANCE = 1.05
"""Joint speed between samples may exceed the ArmSpec limit by this factor (sampling)."""
SLOT_RADIUS_M = 0.02
"""A tray slot is taken when a piece's base centre is this close to it."""
ON_SURFACE_M = 0.01
"""A piece whose base is lower than this stands on the surface."""
STALL_ERROR_RAD = 0.05
"""Watchdog: a revolute joint this far from its setpoint ..."""
STALL_ERROR_M = 0.01
"""... or the quill this far ..."""
STALL_TIMEOUT_S = 0.3
"""... for this long (sim time) stops the arm: its motion is refused as `stalled`."""
SCATTER_CLIP_SIGMAS = 3.0
"""A release's (or a person's) scatter is clipped at this many sigmas (a piece never jumps
into a neighbour)."""
ROUNDOFF = 1e-9
"""Slack for float round-off when a time or a joint value is compared with its bound."""
MARGIN_FACTOR = 1 - 1e-6
"""The all-points-at-once pass applies FK and speed tolerances this much tighter, so that a
point on the edge is also checked one by one (and refused in the same words)."""
HAND_MAX_S = 30.0
"""The longest a person's hand may take to move a piece (its reach takes 1.5-4 s)."""
NUDGE_MAX_M = 0.1
"""A nudge fault moves a piece at most this far."""
BOARD_REACH_M = 0.25
"""place_between's target must lie within this of the board centre in x and in y."""
RUN_MARGIN_S = 10.0
"""`run_trajectory` waits this long past a trajectory's last point before `timeout`."""
RUN_MAX_S = 120.0
"""`run_until_idle`'s default bound."""


@dataclass(frozen=True)
class SimConfig:
    """Everything that shapes one sim instance."""

    cell: cellfile.Cell = cellfile.PAPER_CELL
    """What is where and how it looks (the cell file)."""
    camera: sim_model.CameraConfig | None = None
    """Camera resolution, pose, pose offset, noise; None: the cell's camera, noise-free."""
    seed: int = 0
    """Seeds sensor noise and lighting changes."""
    settle_s: float = SETTLE_S
    """Hold time after a trajectory's last point."""
    sleep: bool = True
    """MuJoCo sleeping islands: pieces at rest are not simulated until something touches,
    grips, releases or moves them (about 10x faster steps during a move). False: every body
    is stepped every step (the old behaviour, for benchmarks and comparisons)."""
    look: sim_look.SceneLook | None = None
    """Pieces, board, lights (services/sim/look.py); None: the cell's look."""
    release_scatter_mm: float | None = 0.0
    """A released piece lands this far off (Gaussian sigma per axis, mm; seeded from `seed`);
    None: the cell's magnet.release_scatter_mm, as the sim service runs it. The default 0 puts
    a piece down where the magnet let go, so an in-process World's placements are exact."""
    slip_accel_m_s2: float | None = None
    """Lateral acceleration of the magnet above which a carried piece slides under it (the
    magnet's grip over the piece's mass, as a friction limit); None: the cell's
    magnet.slip_accel_m_s2; inf: it never slips."""


@dataclass
class _Executor:
    """One arm's running motion."""

    traj: ArmTrajectory
    start_s: float
    setpoints: np.ndarray
    """(k, 6) position and velocity setpoints at physics step k of the motion (linear
    interpolation of the trajectory, the last point held with zero velocity after its end)."""
    events: list[tuple[float, bool]]
    end_s: float
    timestep_s: float
    ctrl: np.ndarray
    """View of the arm's six controls in MjData (position setpoints, then velocities)."""
    qpos: np.ndarray
    """View of the arm's three joint positions in MjData."""
    gripped_at_s: float | None = None
    """Trajectory time of the last grip (for the drop fault)."""
    lagging_since_s: float | None = None
    """Sim time since which the tracking error has been above the watchdog's bound."""
    lag_s: float = 0.0
    """How far the trajectory's own clock is behind sim time since its start: 0 at rate 1,
    growing while the workspace monitor slows or halts the arm (World.motion_rate)."""


def _setpoint_between(setpoints: np.ndarray, k: float) -> np.ndarray:
    """The setpoint at fractional physics step `k`, linear between its two steps. A slowed
    clock advances less than a step per step: rounding to the nearest would hold the
    reference, then jump a whole step: a staircase whose stairs are acceleration spikes at
    the tip (a pawn carried through a slow-down slipped at 4.7 m/s^2, over the magnet's 4)."""
    last = len(setpoints) - 1
    k = min(max(k, 0.0), float(last))
    i = min(int(k), max(last - 1, 0))
    f = k - i if last > 0 else 0.0
    out: np.ndarray = (1.0 - f) * setpoints[i] + f * setpoints[min(i + 1, last)]
    return out


@dataclass
class _Slip:
    """A carried piece's slide under the magnet (World._slide)."""

    eq: int
    """The weld holding it."""
    rel_pos: np.ndarray
    """Its position in the quill's frame at the grip."""
    history: list[tuple[float, float]] = field(default_factory=list)
    """The tip's last xy positions (up to three: the acceleration's finite difference)."""
    vel: tuple[float, float] = (0.0, 0.0)
    """Its sliding velocity relative to the magnet, world xy (m/s); zero while it sticks."""
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """How far it has slid, in the quill's frame (m)."""
    slipped: bool = False
    """It has slid during this carry (logged once)."""


def arm_joint_names(arm: ArmId) -> tuple[str, str, str]:
    """MuJoCo joint names of an arm: shoulder, elbow, quill."""
    return (f"arm_{arm}_shoulder", f"arm_{arm}_elbow", f"arm_{arm}_quill")


def _check_arm(geo: g.Geometry, arm: ArmId) -> g.ArmSpec:
    spec = geo.arms.get(arm)
    if spec is None:
        raise Refused("unknown_arm", f"unknown arm {arm!r}: want w or b")
    return spec


def _check_piece(name: str) -> str:
    try:
        return g.canonical_piece(name)
    except ValueError as exc:
        raise Refused("unknown_piece", str(exc)) from None


def board_assignment(fen: str) -> dict[str, str]:
    """Square -> piece name for a FEN (services.common.pieces rule); Refused naming the fault."""
    try:
        placement = pieces.placement_of(fen)
    except ValueError as exc:
        raise Refused("invalid_fen", f"invalid FEN {fen!r}: {exc}") from None
    try:
        return pieces.assign_pieces(placement)
    except pieces.PieceSetError as exc:
        raise Refused("reserve_exhausted", str(exc)) from None


def _point_columns(traj: ArmTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A trajectory's times (n,), joints (n, 3) and Cartesian setpoints (n, 3)."""
    rows = field_array(
        traj.points, "t_s", "shoulder_rad", "elbow_rad", "quill_m", "x_m", "y_m", "z_m"
    )
    return rows[:, 0], rows[:, 1:4], rows[:, 4:7]


Limits = tuple[tuple[tuple[float, float], float, str], ...]
"""Per joint (shoulder, elbow, quill): range, speed limit, name."""


def joint_limits(spec: g.ArmSpec) -> Limits:
    """An arm's joint ranges and speed limits, as `check_point` reads them."""
    return (
        (spec.shoulder_range_rad, spec.shoulder_max_velocity_rad_s, "shoulder"),
        (spec.elbow_range_rad, spec.elbow_max_velocity_rad_s, "elbow"),
        (spec.quill_range_m, spec.quill_max_velocity_m_s, "quill"),
    )


def _suspect_points(
    spec: g.ArmSpec, limits: Limits, t: np.ndarray, q: np.ndarray, xyz: np.ndarray
) -> np.ndarray:
    """Which points may fail a check (with a margin): every point's checks at once."""
    suspect = ~np.isfinite(q).all(axis=1) | ~np.isfinite(xyz).all(axis=1) | (xyz[:, 2] < -ROUNDOFF)
    for c, ((lo, hi), _, _) in enumerate(limits):
        suspect |= ~((q[:, c] >= lo - ROUNDOFF) & (q[:, c] <= hi + ROUNDOFF))
    fk_err = np.linalg.norm(kin.forward_many(spec, q) - xyz, axis=1)
    suspect |= ~(fk_err < FK_TOLERANCE_M * MARGIN_FACTOR)
    if len(t) > 1:
        dt = np.diff(t)
        with np.errstate(divide="ignore", invalid="ignore"):
            speed = np.abs(np.diff(q, axis=0)) / dt[:, None]
        vmax = np.array([v for _, v, _ in limits]) * VELOCITY_TOLERANCE * MARGIN_FACTOR
        suspect[1:] |= ~(dt > 0) | ~(speed < vmax).all(axis=1)
    out: np.ndarray = suspect
    return out


def _check_magnet_events(traj: ArmTrajectory) -> None:
    """Refused unless the magnet events are in order and within the motion."""
    last_t = traj.points[-1].t_s
    t_prev = -1.0
    for e in traj.magnet_events:
        if not 0 <= e.t_s <= last_t + ROUNDOFF or e.t_s < t_prev:
            raise Refused(
                "bad_trajectory",
                f"magnet event at t={e.t_s} s is outside 0..{last_t:.3f} s or out of order",
            )
        t_prev = e.t_s


def check_point(
    spec: g.ArmSpec, limits: Limits, i: int, p: TrajectoryPoint, prev: TrajectoryPoint | None
) -> None:
    """One trajectory point's checks, in order: joint limits, below the board, FK, speed
    since the point before (Refused naming the first that fails)."""
    q = (p.shoulder_rad, p.elbow_rad, p.quill_m)
    for value, ((lo, hi), _, name) in zip(q, limits, strict=True):
        if not lo - ROUNDOFF <= value <= hi + ROUNDOFF:
            raise Refused(
                "joint_limit",
                f"point {i} (t={p.t_s:.3f} s): {name} {value:.4f} outside its limits [{lo}, {hi}]",
            )
    if p.z_m < -ROUNDOFF:
        raise Refused("below_board", f"point {i}: z {p.z_m:.4f} m is below the board")
    fx, fy, fz = kin.forward(spec, kin.Joints(*q))
    err = math.dist((fx, fy, fz), (p.x_m, p.y_m, p.z_m))
    if err > FK_TOLERANCE_M:
        raise Refused(
            "bad_trajectory",
            f"point {i}: Cartesian setpoint is {err * 1e3:.1f}"
            " mm from the forward kinematics of its joints",
        )
    if prev is not None:
        dt = p.t_s - prev.t_s
        if not dt > 0:
            raise Refused("bad_trajectory", f"point {i}: t_s does not increase")
        pq = (prev.shoulder_rad, prev.elbow_rad, prev.quill_m)
        for value, before, (_, vmax, name) in zip(q, pq, limits, strict=True):
            speed = abs(value - before) / dt
            if speed > vmax * VELOCITY_TOLERANCE:
                raise Refused(
                    "velocity_limit",
                    f"point {i} (t={p.t_s:.3f} s): {name} "
                    f"speed {speed:.3f} exceeds its limit {vmax}",
                )


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


class World:
    """The simulated cell. Not thread-safe: one caller at a time."""

    def __init__(self, config: SimConfig | None = None):
        self.config = config or SimConfig()
        self.cell = self.config.cell
        self.geo = self.cell.geometry
        self.look = self.config.look or sim_look.SceneLook.from_cell(self.cell)
        magnet = self.cell.magnet
        self.release_scatter_mm = (
            magnet.release_scatter_mm
            if self.config.release_scatter_mm is None
            else self.config.release_scatter_mm
        )
        """Sigma of a release's landing, per axis (mm)."""
        self.slip_accel_m_s2 = (
            magnet.slip_accel_m_s2
            if self.config.slip_accel_m_s2 is None
            else self.config.slip_accel_m_s2
        )
        """Lateral magnet acceleration above which a carried piece slides."""
        self.camera = self.config.camera or replace(
            sim_model.CameraConfig.from_cell(self.cell.camera), noise_std=0.0, lighting_jitter=0.0
        )
        self.model = mujoco.MjModel.from_xml_string(
            sim_model.build_mjcf(self.camera, self.cell, look=self.look)
        )
        sim_look.apply_textures(self.model, self.look)
        self.data = mujoco.MjData(self.model)
        self._rng = np.random.default_rng(self.config.seed)
        self._magnet_rng = np.random.default_rng([self.config.seed, 1])
        """Release scatter: its own stream, so the camera's noise stays what it was."""
        self._slip: dict[ArmId, _Slip] = {}
        """Arms carrying a piece while slipping is on: the magnet's motion and the slide."""
        m = self.model
        self._index_pieces()
        self._index_arms()
        self._init_arm_state()
        self._renderer: mujoco.Renderer | None = None
        self._base_headlight = (m.vis.headlight.ambient.copy(), m.vis.headlight.diffuse.copy())
        self._base_lights = (m.light_ambient.copy(), m.light_diffuse.copy())
        self._piece_tree = {n: int(m.body_treeid[b]) for n, b in self._piece_body.items()}
        self._piece_ids = np.array([self._piece_body[n] for n in g.ALL_PIECES])
        self._bake = ShadowBake(m, self.look, self._piece_ids) if self.look.baked_shadows else None
        self.hand = HandBody(m)
        """The spectator's hand (services/sim/hand.py): parked until given a reach."""
        self.motion_rate: Callable[[float], float] | None = None
        """Rate of every trajectory's clock at a sim time (the workspace monitor's controlled
        stop and resume, services/sim/safety.py); None: 1, as fast as planned."""
        self.reset_arms()
        mujoco.mj_forward(m, self.data)
        # Sleeping goes on only after the first forward pass: switched on in a fresh MjData
        # that pass fails (a contact frame between bodies not yet positioned).
        if self.config.sleep:
            m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)

    def _init_arm_state(self) -> None:
        """Each arm's magnet, held piece and motion, and the faults armed (none yet)."""
        self._magnet_on: dict[str, bool] = dict.fromkeys(g.ARM_IDS, False)
        self._holding: dict[ArmId, str | None] = dict.fromkeys(g.ARM_IDS, None)
        self._exec: dict[ArmId, _Executor | None] = dict.fromkeys(g.ARM_IDS, None)
        self._done: dict[str, TrajectoryDone | None] = dict.fromkeys(g.ARM_IDS, None)
        self._stalled: dict[str, str | None] = dict.fromkeys(g.ARM_IDS, None)
        self._drop_after_s: dict[str | None, float] = {}
        """Armed drop faults: arm (None: any) -> seconds after the next grip."""
        self._place_at: dict[str, tuple[float, float]] = {}
        """Armed place_between faults: piece -> where its next teleport puts it."""
        self._gains = (self.model.actuator_gainprm.copy(), self.model.actuator_biasprm.copy())
        self.fault_log: list[str] = []
        """What the injected faults did, in order (tests and logs)."""

    def _index_pieces(self) -> None:
        """Each piece's joint addresses (position, velocity) and body in the model."""
        m = self.model
        self._piece_qadr: dict[str, int] = {}
        self._piece_dadr: dict[str, int] = {}
        self._piece_body: dict[str, int] = {}
        for n in g.ALL_PIECES:
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
            self._piece_qadr[n] = int(m.jnt_qposadr[j])
            self._piece_dadr[n] = int(m.jnt_dofadr[j])
            self._piece_body[n] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"piece_{n}")

    def _index_arms(self) -> None:
        """Each arm's joints, actuators, tip site, quill body and magnet welds in the model;
        RuntimeError unless its actuators and joints are contiguous (the executor writes them
        as one slice each)."""
        m = self.model
        self._arm_qadr: dict[str, list[int]] = {}
        self._arm_dadr: dict[str, list[int]] = {}
        self._arm_pos_act: dict[str, list[int]] = {}
        self._arm_vel_act: dict[str, list[int]] = {}
        self._tip_site: dict[str, int] = {}
        self._quill_body: dict[str, int] = {}
        self._ctrl_slice: dict[str, slice] = {}
        self._qpos_slice: dict[str, slice] = {}
        for a in g.ARM_IDS:
            names = arm_joint_names(a)
            js = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
            self._arm_qadr[a] = qadr = [int(m.jnt_qposadr[j]) for j in js]
            self._arm_dadr[a] = [int(m.jnt_dofadr[j]) for j in js]
            self._arm_pos_act[a] = [
                mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{n}_pos") for n in names
            ]
            self._arm_vel_act[a] = [
                mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{n}_vel") for n in names
            ]
            self._tip_site[a] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"arm_{a}_tip")
            self._quill_body[a] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"arm_{a}_quill")
            acts = [*self._arm_pos_act[a], *self._arm_vel_act[a]]
            if acts != list(range(acts[0], acts[0] + 2 * len(names))) or qadr != list(
                range(qadr[0], qadr[0] + len(names))
            ):
                raise RuntimeError(
                    f"arm {a}: actuators or joints are not contiguous in the "
                    "model; the executor writes them as one slice"
                )
            self._ctrl_slice[a] = slice(acts[0], acts[0] + 2 * len(names))
            self._qpos_slice[a] = slice(qadr[0], qadr[0] + len(names))
        self._weld: dict[tuple[str, str], int] = {
            (a, n): mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"weld_{a}_{n}")
            for a in g.ARM_IDS
            for n in g.ALL_PIECES
        }

    # --- state ---------------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated time."""
        return float(self.data.time)

    def joints(self, arm: ArmId) -> kin.Joints:
        """An arm's measured joint positions."""
        q = self.data.qpos[self._arm_qadr[_check_arm(self.geo, arm).arm]]
        return kin.Joints(float(q[0]), float(q[1]), float(q[2]))

    def arm_pose(self, arm: ArmId) -> tuple[float, float, float, float, float, float]:
        """An arm's measured shoulder, elbow (rad), quill (m) and tip x, y, z (m) in one read:
        the motion loop asks for it dozens of times a second of sim time."""
        a = _check_arm(self.geo, arm).arm
        s, e, u = self.data.qpos[self._qpos_slice[a]].tolist()
        x, y, z = self.data.site_xpos[self._tip_site[a]].tolist()
        return (s, e, u, x, y, z)

    def tip_xyz(self, arm: ArmId) -> tuple[float, float, float]:
        """MuJoCo's magnet-tip site position (board frame)."""
        p = self.data.site_xpos[self._tip_site[_check_arm(self.geo, arm).arm]]
        return (float(p[0]), float(p[1]), float(p[2]))

    def holding(self, arm: ArmId) -> str | None:
        """The piece welded to an arm's magnet."""
        return self._holding[_check_arm(self.geo, arm).arm]

    def magnet_on(self, arm: ArmId) -> bool:
        """An arm's magnet state."""
        return self._magnet_on[_check_arm(self.geo, arm).arm]

    def arm_dofs(self, arm: ArmId) -> list[int]:
        """An arm's three dof addresses (shoulder, elbow, quill) in qvel."""
        return self._arm_dadr[_check_arm(self.geo, arm).arm]

    def busy(self, arm: ArmId) -> bool:
        """True while an arm runs a motion."""
        return self._exec[_check_arm(self.geo, arm).arm] is not None

    def path_ahead(
        self, arm: ArmId, horizon_s: float, samples: int = 8
    ) -> tuple[np.ndarray, ArmTrajectory] | None:
        """A moving arm's joint setpoints (samples, 3) from where its trajectory's clock is
        now to `horizon_s` of that clock ahead (the workspace monitor's path), and the
        trajectory; None at rest."""
        ex = self._exec[_check_arm(self.geo, arm).arm]
        if ex is None:
            return None
        last = len(ex.setpoints) - 1
        k0 = min(max(int((self.time_s - ex.start_s - ex.lag_s) / ex.timestep_s), 0), last)
        k1 = min(k0 + int(horizon_s / ex.timestep_s), last)
        ks = np.linspace(k0, k1, samples).round().astype(int)
        return ex.setpoints[ks, :3].copy(), ex.traj

    def arm_state(self, arm: ArmId) -> ArmState:
        """An arm's state message."""
        s, e, u, x, y, z = self.arm_pose(arm)
        return ArmState(
            arm=arm,
            stamp_s=self.time_s,
            x_m=x,
            y_m=y,
            z_m=z,
            shoulder_rad=s,
            elbow_rad=e,
            quill_m=u,
            magnet_on=self._magnet_on[arm],
            holding=self._holding[arm],
            busy=self._exec[arm] is not None,
        )

    def piece_pose(self, name: str) -> PiecePose:
        """Ground truth of one piece: base centre, tilt, square."""
        name = _check_piece(name)
        b = self._piece_body[name]
        p = self.data.xpos[b]
        zz = float(self.data.xmat[b][8])
        tilt = math.acos(max(-1.0, min(1.0, zz)))
        square = self.geo.square_at(float(p[0]), float(p[1]))
        return PiecePose(
            piece=name,
            x_m=float(p[0]),
            y_m=float(p[1]),
            z_m=float(p[2]),
            tilt_rad=tilt,
            square=square,
        )

    def piece_poses(self) -> list[PiecePose]:
        """Ground truth of every piece (start set and reserve)."""
        return [self.piece_pose(n) for n in g.ALL_PIECES]

    def piece_positions_m(self) -> np.ndarray:
        """Base centre of every piece, one row a piece in `g.ALL_PIECES` order (a copy): the
        recording samples this many times a second, and one array read is cheaper than
        `piece_poses`."""
        return np.array(self.data.xpos[self._piece_ids])

    def piece_quaternions(self) -> np.ndarray:
        """Orientation (w, x, y, z) of every piece, rows as `piece_positions_m` (a copy)."""
        return np.array(self.data.xquat[self._piece_ids])

    def piece_on(self, square: str) -> str | None:
        """The piece standing on a square (base on the surface, centre inside it)."""
        for n in g.ALL_PIECES:
            pose = self.piece_pose(n)
            if pose.square == square and pose.z_m < ON_SURFACE_M and self._held_by(n) is None:
                return n
        return None

    def board(self) -> dict[str, str]:
        """Square -> piece name for every occupied square."""
        out: dict[str, str] = {}
        for n in g.ALL_PIECES:
            pose = self.piece_pose(n)
            if pose.square and pose.z_m < ON_SURFACE_M and self._held_by(n) is None:
                out[pose.square] = n
        return out

    def _held_by(self, piece: str) -> str | None:
        return next((a for a, p in self._holding.items() if p == piece), None)

    # --- placing pieces --------------------------------------------------------------------------

    def _place(self, name: str, x: float, y: float, yaw: float = 0.0) -> None:
        qa, da = self._piece_qadr[name], self._piece_dadr[name]
        self.data.qpos[qa : qa + 3] = (x, y, 0.0)
        self.data.qpos[qa + 3 : qa + 7] = _yaw_quat(yaw)
        self.data.qvel[da : da + 6] = 0.0

    def _wake(self, pieces: list[str] | None = None) -> None:
        """Let pieces settle again before they may sleep (after mj_forward). MuJoCo wakes a
        sleeping piece whose qpos was written, that is touched by a moving body or welded to
        the awake arm; but a piece that stood still under the magnet has its sleep countdown
        already run out and would freeze in mid-air the step it is released. Restarting the
        countdown gives it mjMINAWAKE steps to start falling. None: every piece (a reset)."""
        if not self.config.sleep:
            return
        asleep = self.data.tree_asleep
        trees = [self._piece_tree[n] for n in (g.ALL_PIECES if pieces is None else pieces)]
        if any(asleep[t] >= 0 for t in trees):
            # Still asleep (should not happen after a qpos write): wake the whole world the
            # only way the Python API offers, one forward pass with sleeping off.
            flags = self.model.opt.enableflags
            self.model.opt.enableflags = flags & ~int(mujoco.mjtEnableBit.mjENBL_SLEEP)
            mujoco.mj_forward(self.model, self.data)
            self.model.opt.enableflags = flags
            mujoco.mj_forward(self.model, self.data)
        for t in trees:
            asleep[t] = min(int(asleep[t]), -(1 + mujoco.mjMINAWAKE))

    def sleeping_pieces(self) -> int:
        """How many pieces MuJoCo does not simulate now (0 with sleeping off)."""
        asleep = self.data.tree_asleep
        return sum(1 for t in self._piece_tree.values() if asleep[t] >= 0)

    def free_tray_slot(self, arm: ArmId, *, ignore: str | None = None) -> int:
        """Index of an arm's first free tray slot; Refused when the tray is full."""
        _check_arm(self.geo, arm)
        poses = [p for p in self.piece_poses() if p.piece != ignore]
        for s in range(self.geo.trays.slots):
            sx, sy = self.geo.tray_slot_xy(arm, s)
            if not any(math.hypot(p.x_m - sx, p.y_m - sy) < SLOT_RADIUS_M for p in poses):
                return s
        raise Refused(
            "tray_full", f"arm {arm}'s tray has no free slot (all {self.geo.trays.slots})"
        )

    def teleport(self, piece: str, space: str) -> str:
        """Put a piece upright on a square, or (`off`) into the next free slot of the tray of
        the arm that captures it (the opponent's), or (`reserve`) a reserve piece back to its
        reserve slot. Returns where it went."""
        name, x, y, where = self._destination(piece, space)
        self._place(name, x, y)
        mujoco.mj_forward(self.model, self.data)
        self._wake([name])
        return where

    def move_by_hand(
        self, piece: str, space: str, on_step: Callable[[], None] | None = None
    ) -> str:
        """A person's hand moves the piece where `teleport` would put it, with a person's
        scatter, and withdraws; sim time passes (1.5-4 s). The hand comes from the side of the
        piece's colour, a captured piece's (`off`) from the capturer's. `on_step` is called
        after every physics step (the recording). Returns where it went."""
        where = self.start_carry(piece, space, self.time_s)
        for _ in range(int(HAND_MAX_S / self.model.opt.timestep)):
            if self.hand.reach is None:
                break
            self.step()
            if on_step is not None:
                on_step()
        self.hand.carried = None
        mujoco.mj_forward(self.model, self.data)
        return where

    def start_carry(self, piece: str, space: str, start_s: float) -> str:
        """Start a person's hand moving the piece where `teleport` would put it (with their
        scatter) from sim time `start_s`; the steps that follow move it (`move_by_hand`, or a
        trajectory's: the early mover who moves a piece before the robot has finished).
        Returns where it goes."""
        name, x, y, where = self._destination(piece, space)
        white = g.piece_color_type(name)[0] == "white"
        human_side = -1.0 if white != (space == "off") else 1.0
        sigma = HUMAN_SCATTER_M
        clip = SCATTER_CLIP_SIGMAS * sigma
        dx, dy = np.clip(self._magnet_rng.normal(0.0, sigma, 2), -clip, clip)
        kind = g.piece_color_type(name)[1]
        qa = self._piece_qadr[name]
        px, py = self.data.qpos[qa : qa + 2].tolist()
        self.hand.start(
            carry_for(
                (px, py),
                self.geo.pieces[kind].height_m,
                (x + float(dx), y + float(dy)),
                start_s,
                human_side,
                self._magnet_rng,
            )
        )
        self.hand.carried = name
        return where

    def _hold_in_hand(self, carry: Carry) -> None:
        """The carried piece follows the fingertips (upright, its top in them) while held,
        and stands still where the fingers let go of it."""
        name = self.hand.carried
        pos = carry.position()
        if name is None or pos is None:
            return
        if carry.carrying:
            kind = g.piece_color_type(name)[1]
            qa, da = self._piece_qadr[name], self._piece_dadr[name]
            self.data.qpos[qa : qa + 3] = (pos[0], pos[1], pos[2] - self.geo.pieces[kind].height_m)
            self.data.qpos[qa + 3 : qa + 7] = (1.0, 0.0, 0.0, 0.0)
            self.data.qvel[da : da + 6] = 0.0
            carry.held = True
        elif carry.held:
            carry.held = False
            self._wake([name])

    def _destination(self, piece: str, space: str) -> tuple[str, float, float, str]:
        """Where `teleport` puts a piece: its name, base x, y and the space in words."""
        name = _check_piece(piece)
        holder = self._held_by(name)
        if holder is not None:
            raise Refused("piece_held", f"{name} is held by arm {holder}'s magnet")
        if space == "off":
            arm = pieces.tray_arm_for(name)
            slot = self.free_tray_slot(arm, ignore=name)
            x, y = self.geo.tray_slot_xy(arm, slot)
            where = tray_space(arm, slot)
        elif space == "reserve":
            if name not in g.RESERVE_PIECES:
                raise Refused(
                    "not_reserve", f"{name} is a start piece; only reserve pieces go to `reserve`"
                )
            x, y = self.geo.reserve_slot_xy(name)
            where = "reserve"
        elif name in self._place_at:
            x, y = self._place_at.pop(name)
            where = f"({x:.3f}, {y:.3f}) instead of {space} (place_between fault)"
            self.fault_log.append(f"{name} put down at {where}")
        elif g.is_square(space):
            other = self.piece_on(space)
            if other is not None and other != name:
                raise Refused("occupied", f"square {space} is occupied by {other}")
            x, y = self.geo.square_center(space)
            where = space
        else:
            raise Refused("unknown_space", f"unknown space {space!r}: want a1..h8, off or reserve")
        return name, x, y, where

    def reset(self, fen: str) -> dict[str, str]:
        """Set up a position: the start set first, then the reserve; others to the trays (start
        pieces, in the capturing arm's tray) or their reserve slots. Arms to rest, magnets off.
        Returns square -> piece name."""
        assignment = board_assignment(fen)
        for a in g.ARM_IDS:
            self._exec[a] = None
            self._release(a)
            self._magnet_on[a] = False
        used = set(assignment.values())
        for sq, n in assignment.items():
            self._place(n, *self.geo.square_center(sq))
        for arm, lacking in pieces.start_trays(assignment).items():
            for slot, n in enumerate(lacking):
                self._place(n, *self.geo.tray_slot_xy(arm, slot))
        for n in g.RESERVE_PIECES:
            if n not in used:
                self._place(n, *self.geo.reserve_slot_xy(n))
        self.reset_arms()
        mujoco.mj_forward(self.model, self.data)
        self._wake()
        return assignment

    # --- faults (sim only) -------------------------------------------------------------------

    def nudge(self, piece: str, dx_m: float, dy_m: float) -> str:
        """Push a piece standing on the surface by (dx, dy), keeping its orientation."""
        name = _check_piece(piece)
        holder = self._held_by(name)
        if holder is not None:
            raise Refused("piece_held", f"{name} is held by arm {holder}'s magnet")
        finite = math.isfinite(dx_m) and math.isfinite(dy_m)
        if not finite or math.hypot(dx_m, dy_m) > NUDGE_MAX_M:
            raise Refused(
                "bad_fault", f"nudge ({dx_m}, {dy_m}) m: want finite, at most {NUDGE_MAX_M:g} m"
            )
        qa, da = self._piece_qadr[name], self._piece_dadr[name]
        self.data.qpos[qa] += dx_m
        self.data.qpos[qa + 1] += dy_m
        self.data.qvel[da : da + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._wake([name])
        p = self.piece_pose(name)
        what = (
            f"{name} nudged by ({dx_m * 1e3:.1f}, {dy_m * 1e3:.1f}) mm to "
            f"({p.x_m:.4f}, {p.y_m:.4f}) on {p.square}"
        )
        self.fault_log.append(what)
        return what

    def drop_next_carry(self, arm: ArmId | None, after_s: float) -> str:
        """Arm a drop: during the next trajectory of `arm` (None: either) the magnet lets go
        `after_s` after it gripped."""
        if arm is not None:
            _check_arm(self.geo, arm)
        if not (math.isfinite(after_s) and after_s >= 0):
            raise Refused("bad_fault", f"drop_after_s {after_s}: want >= 0")
        self._drop_after_s[arm] = after_s
        return f"armed: arm {arm or 'w/b'} drops its next carry {after_s:.2f} s after the grip"

    def place_between(self, piece: str, x_m: float, y_m: float) -> str:
        """Arm a sloppy hand: the next teleport of `piece` puts it down at (x, y)."""
        name = _check_piece(piece)
        if not (abs(x_m) < BOARD_REACH_M and abs(y_m) < BOARD_REACH_M):
            raise Refused("bad_fault", f"place_between ({x_m}, {y_m}) is not on the board")
        self._place_at[name] = (x_m, y_m)
        return f"armed: the next teleport of {name} puts it at ({x_m:.3f}, {y_m:.3f})"

    def jam(self, arm: ArmId) -> str:
        """Take the drive off an arm's shoulder (a blocked arm): its setpoints go unfollowed."""
        a = _check_arm(self.geo, arm).arm
        for act in (self._arm_pos_act[a][0], self._arm_vel_act[a][0]):
            self.model.actuator_gainprm[act, :] = 0.0
            self.model.actuator_biasprm[act, :] = 0.0
        self.fault_log.append(f"arm {a}'s shoulder jammed")
        return f"arm {a}'s shoulder jammed"

    def clear_faults(self) -> str:
        """Undo every fault: drives back, armed faults disarmed (moved pieces stay moved)."""
        self.model.actuator_gainprm[:] = self._gains[0]
        self.model.actuator_biasprm[:] = self._gains[1]
        self._drop_after_s.clear()
        self._place_at.clear()
        return "faults cleared"

    def take_stall(self, arm: ArmId) -> str | None:
        """The watchdog's report when it stopped an arm's motion (once)."""
        msg = self._stalled[arm]
        self._stalled[arm] = None
        return msg

    def reset_arms(self) -> None:
        """Both arms to their rest pose, at rest, magnets off, no motion."""
        for a, spec in self.geo.arms.items():
            j = kin.inverse(spec, *spec.rest_xyz_m)
            q = (j.shoulder_rad, j.elbow_rad, j.quill_m)
            self.data.qpos[self._arm_qadr[a]] = q
            self.data.qvel[self._arm_dadr[a]] = 0.0
            self._set_ctrl(a, q, (0.0, 0.0, 0.0))
            self._exec[a] = None

    def _set_ctrl(
        self,
        arm: ArmId,
        q: tuple[float, float, float] | np.ndarray,
        v: tuple[float, float, float] | np.ndarray,
    ) -> None:
        self.data.ctrl[self._arm_pos_act[arm]] = q
        self.data.ctrl[self._arm_vel_act[arm]] = v

    # --- magnet ----------------------------------------------------------------------------------

    def piece_under_magnet(self, arm: ArmId) -> str | None:
        """The piece directly under the tip and touching it (within a few mm), if any."""
        tip = np.array(self.tip_xyz(arm))
        best: tuple[float, str] | None = None
        for n in g.ALL_PIECES:
            if self._held_by(n) is not None:
                continue
            b = self._piece_body[n]
            _, kind = g.piece_color_type(n)
            axis = self.data.xmat[b].reshape(3, 3)[:, 2]
            top = self.data.xpos[b] + axis * self.geo.pieces[kind].height_m
            horiz = math.hypot(tip[0] - top[0], tip[1] - top[1])
            gap = abs(tip[2] - top[2])
            if (
                horiz <= self.cell.magnet.grip_radius_m
                and gap <= MAGNET_CAPTURE_GAP_M
                and (best is None or horiz < best[0])
            ):
                best = (horiz, n)
        return best[1] if best else None

    def set_magnet(self, arm: ArmId, on: bool) -> str | None:
        """Switch a magnet. On: weld the piece under it (if any) at its current relative pose.
        Off: release. Returns the piece gripped (on) or released (off)."""
        spec = _check_arm(self.geo, arm)
        a = spec.arm
        if not on:
            released = self._release(a, scatter=True)
            self._magnet_on[a] = False
            return released
        self._magnet_on[a] = True
        if self._holding[a] is not None:
            return self._holding[a]
        mujoco.mj_forward(self.model, self.data)
        piece = self.piece_under_magnet(a)
        if piece is None:
            return None
        eq = self._weld[(a, piece)]
        b1, b2 = self._quill_body[a], self._piece_body[piece]
        # relpose = pose of body2 (piece) in body1's (quill) frame.
        q1_inv = np.zeros(4)
        mujoco.mju_negQuat(q1_inv, self.data.xquat[b1])
        rel_pos = np.zeros(3)
        mujoco.mju_rotVecQuat(rel_pos, self.data.xpos[b2] - self.data.xpos[b1], q1_inv)
        rel_quat = np.zeros(4)
        mujoco.mju_mulQuat(rel_quat, q1_inv, self.data.xquat[b2])
        self.model.eq_data[eq, 0:3] = 0.0
        self.model.eq_data[eq, 3:6] = rel_pos
        self.model.eq_data[eq, 6:10] = rel_quat
        self.data.eq_active[eq] = 1
        self._holding[a] = piece
        if math.isfinite(self.slip_accel_m_s2):
            self._slip[a] = _Slip(eq=eq, rel_pos=rel_pos.copy())
        return piece

    def _release(self, arm: ArmId, *, scatter: bool = False) -> str | None:
        piece = self._holding[arm]
        self._slip.pop(arm, None)
        if piece is not None:
            self.data.eq_active[self._weld[(arm, piece)]] = 0
            sigma = self.release_scatter_mm * 1e-3
            if scatter and sigma > 0:
                d = np.clip(
                    self._magnet_rng.normal(0.0, sigma, 2),
                    -SCATTER_CLIP_SIGMAS * sigma,
                    SCATTER_CLIP_SIGMAS * sigma,
                )
                qa = self._piece_qadr[piece]
                self.data.qpos[qa : qa + 2] += d
                mujoco.mj_forward(self.model, self.data)
            self._wake([piece])
        self._holding[arm] = None
        return piece

    def _slide(self, arm: ArmId, slip: _Slip) -> None:
        """The carried piece under a magnet that accelerates sideways: it sticks while the
        magnet's grip (slip_accel_m_s2, as a friction limit) can pull it along, and slides
        against that friction when it cannot; the weld's anchor follows the slide. Slid
        farther than the magnet's capture radius, the piece is lost (it falls)."""
        d = self.data
        x, y = d.site_xpos[self._tip_site[arm], :2].tolist()
        slip.history.append((x, y))
        if len(slip.history) < 3:
            return
        (x0, y0), (x1, y1), _ = slip.history
        del slip.history[0]
        dt = float(self.model.opt.timestep)
        ax, ay = (x - 2 * x1 + x0) / (dt * dt), (y - 2 * y1 + y0) / (dt * dt)
        limit = self.slip_accel_m_s2
        a = math.hypot(ax, ay)
        vx, vy = slip.vel
        v = math.hypot(vx, vy)
        if v == 0.0:
            if a <= limit:
                return
            rx, ry = -(a - limit) * ax / a, -(a - limit) * ay / a
            if not slip.slipped:
                slip.slipped = True
                self.fault_log.append(
                    f"arm {arm}: {self._holding[arm]} slipped under the "
                    f"magnet (lateral acceleration {a:.2f} m/s^2 > "
                    f"{limit:.2f})"
                )
        else:
            rx, ry = -ax - limit * vx / v, -ay - limit * vy / v
        nvx, nvy = vx + rx * dt, vy + ry * dt
        if v > 0.0 and nvx * vx + nvy * vy <= 0.0:
            nvx = nvy = 0.0  # friction stopped the slide: the piece sticks again
        slip.vel = (nvx, nvy)
        # The slide, from the world into the quill's frame (where the weld holds the piece).
        r = d.xmat[self._quill_body[arm]].reshape(3, 3)
        slip.offset += r[:2, :].T @ np.array([nvx * dt, nvy * dt])
        self.model.eq_data[slip.eq, 3:6] = slip.rel_pos + slip.offset
        if math.hypot(slip.offset[0], slip.offset[1]) > self.cell.magnet.grip_radius_m:
            lost = self._release(arm)
            self.fault_log.append(f"arm {arm}: {lost} slid off the magnet and fell")

    # --- motion ----------------------------------------------------------------------------------

    def check_trajectory(self, traj: ArmTrajectory) -> None:
        """Raise Refused naming the first fault: arm, timing, joint or velocity limits, FK
        mismatch, a start away from the arm's pose, magnet events outside the motion."""
        self._check_trajectory(traj, *_point_columns(traj))

    def _check_trajectory(
        self, traj: ArmTrajectory, t: np.ndarray, q: np.ndarray, xyz: np.ndarray
    ) -> None:
        spec = _check_arm(self.geo, traj.arm)
        pts = traj.points
        if not pts:
            raise Refused("bad_trajectory", "trajectory has no points")
        if not traj.sample_period_s > 0:
            raise Refused("bad_trajectory", "sample_period_s must be positive")
        if abs(pts[0].t_s) > ROUNDOFF:
            raise Refused("bad_trajectory", f"first point at t={pts[0].t_s} s, want 0")
        limits = joint_limits(spec)
        # Every point at once first, with a margin, then the points that may fail one by one
        # in order: the first fault, and its message, are those of a check point by point.
        for i in np.flatnonzero(_suspect_points(spec, limits, t, q, xyz)).tolist():
            check_point(spec, limits, i, pts[i], pts[i - 1] if i > 0 else None)
        now = self.joints(spec.arm)
        first = pts[0]
        if (
            abs(first.shoulder_rad - now.shoulder_rad) > START_TOLERANCE_RAD
            or abs(first.elbow_rad - now.elbow_rad) > START_TOLERANCE_RAD
            or abs(first.quill_m - now.quill_m) > START_TOLERANCE_M
        ):
            raise Refused(
                "bad_start",
                f"trajectory starts at joints ({first.shoulder_rad:.3f}, "
                f"{first.elbow_rad:.3f}, {first.quill_m:.4f}), arm {spec.arm} is at "
                f"({now.shoulder_rad:.3f}, {now.elbow_rad:.3f}, {now.quill_m:.4f})",
            )
        _check_magnet_events(traj)
        if self.busy(spec.arm):
            raise Refused("busy", f"arm {spec.arm} is already moving")

    def start_trajectory(self, traj: ArmTrajectory) -> None:
        """Validate, then let the arm follow the trajectory from now on (see step())."""
        t, q, xyz = _point_columns(traj)
        self._check_trajectory(traj, t, q, xyz)
        v = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
        if len(t) > 1:
            v[0] = 0.0
            v[-1] = 0.0
        end_s = float(t[-1]) + self.config.settle_s
        dt = float(self.model.opt.timestep)
        tau = np.arange(math.ceil(end_s / dt) + 2) * dt
        setpoints = np.empty((len(tau), 6))
        for c in range(3):
            setpoints[:, c] = np.interp(tau, t, q[:, c])
            setpoints[:, 3 + c] = np.interp(tau, t, v[:, c])
        setpoints[tau >= t[-1], 3:] = 0.0
        self._done[traj.arm] = None
        self._stalled[traj.arm] = None
        self._exec[traj.arm] = _Executor(
            traj=traj,
            start_s=self.time_s,
            setpoints=setpoints,
            events=[(e.t_s, e.on) for e in traj.magnet_events],
            end_s=end_s,
            timestep_s=dt,
            ctrl=self.data.ctrl[self._ctrl_slice[traj.arm]],
            qpos=self.data.qpos[self._qpos_slice[traj.arm]],
        )

    def abort_motion(self, arm: ArmId) -> None:
        """Stop an arm's motion where it stands (setpoint = measured pose, zero velocity),
        magnet as it is: a motion refused in the middle (the workspace stayed occupied)."""
        ex = self._exec[arm]
        if ex is None:
            return
        self._exec[arm] = None
        self._set_ctrl(arm, ex.qpos.copy(), (0.0, 0.0, 0.0))

    def take_done(self, arm: ArmId) -> TrajectoryDone | None:
        """The finished-motion report of an arm, once (None while moving or never moved)."""
        done = self._done[arm]
        self._done[arm] = None
        return done

    def step(self, n: int = 1) -> None:
        """Advance physics n steps, feeding each running executor its setpoints."""
        m, d, execs = self.model, self.data, self._exec
        if self.motion_rate is not None or self.hand.reach is not None:
            self._step_watched(n)
            return
        for _ in range(n):
            for a, ex in execs.items():
                if ex is not None:
                    self._drive(a, ex)
            mujoco.mj_step(m, d)
            for a, ex in execs.items():
                if ex is not None:
                    self._watch(a, ex)
            if self._slip:
                for a, slip in list(self._slip.items()):
                    self._slide(a, slip)

    def _step_watched(self, n: int) -> None:
        """`step` with the monitor's clock rate and the spectator's hand (kept apart so that
        games without them pay nothing for either)."""
        m, d, execs = self.model, self.data, self._exec
        dt = float(m.opt.timestep)
        for _ in range(n):
            rate = 1.0 if self.motion_rate is None else self.motion_rate(float(d.time))
            for a, ex in execs.items():
                if ex is not None:
                    self._drive(a, ex, rate)
            hand = self.hand.reach is not None
            if hand:
                self.hand.place(d, float(d.time), dt)
                if isinstance(self.hand.reach, Carry):
                    self._hold_in_hand(self.hand.reach)
            mujoco.mj_step(m, d)
            if hand:
                self.hand.count_contacts(d)
            self._after_watched_step(rate, dt)

    def _after_watched_step(self, rate: float, dt: float) -> None:
        """The executors fall behind their setpoints by the slowed clock; watchdog; slips."""
        for a, ex in self._exec.items():
            if ex is not None:
                ex.lag_s += dt * (1.0 - rate)
                self._watch(a, ex)
        if self._slip:
            for a, slip in list(self._slip.items()):
                self._slide(a, slip)

    def _watch(self, arm: ArmId, ex: _Executor) -> None:
        """The watchdog: an arm that lags its setpoints too far for too long is stopped where
        it is (setpoint = measured pose, zero velocity). The magnet stays as it is: letting a
        stuck arm drop its piece would only add a second fault."""
        s, e, u = ex.qpos.tolist()
        ts, te, tu = ex.ctrl[:3].tolist()
        if (
            abs(ts - s) <= STALL_ERROR_RAD
            and abs(te - e) <= STALL_ERROR_RAD
            and abs(tu - u) <= STALL_ERROR_M
        ):
            ex.lagging_since_s = None
            return
        q = ex.qpos
        err = np.abs(ex.ctrl[:3] - q)
        bound = np.array([STALL_ERROR_RAD, STALL_ERROR_RAD, STALL_ERROR_M])
        if ex.lagging_since_s is None:
            ex.lagging_since_s = self.time_s
            return
        if self.time_s - ex.lagging_since_s < STALL_TIMEOUT_S:
            return
        names = ("shoulder", "elbow", "quill")
        worst = int(np.argmax(err / bound))
        unit = "m" if worst == 2 else "rad"
        self._exec[arm] = None
        self._set_ctrl(arm, q.copy(), (0.0, 0.0, 0.0))
        self._stalled[arm] = (
            f"arm {arm} stalled at t={self.time_s - ex.start_s:.2f} s of its trajectory: "
            f"{names[worst]} {float(err[worst]):.3f} {unit} from its setpoint for "
            f"{STALL_TIMEOUT_S} s; stopped where it is, magnet "
            f"{'on' if self._magnet_on[arm] else 'off'}"
        )
        self.fault_log.append(self._stalled[arm] or "")

    def _drive(self, arm: ArmId, ex: _Executor, rate: float = 1.0) -> None:
        tau = self.data.time - ex.start_s - ex.lag_s
        while ex.events and ex.events[0][0] <= tau + ROUNDOFF:
            _, on = ex.events.pop(0)
            if self.set_magnet(arm, on) and on:
                ex.gripped_at_s = tau
        if ex.gripped_at_s is not None and self._holding[arm] is not None:
            after = self._drop_after_s.get(arm, self._drop_after_s.get(None))
            if after is not None and tau - ex.gripped_at_s >= after:
                self._drop_after_s.pop(arm, None)
                self._drop_after_s.pop(None, None)
                dropped = self.set_magnet(arm, False)
                self.fault_log.append(
                    f"arm {arm} dropped {dropped} {after:.2f} s after the "
                    "grip (drop_next_carry fault)"
                )
        if tau >= ex.end_s:
            self._exec[arm] = None
            x, y, z = self.tip_xyz(arm)
            self._done[arm] = TrajectoryDone(
                arm=arm,
                duration_s=self.time_s - ex.start_s,
                stamp_s=self.time_s,
                final_x_m=x,
                final_y_m=y,
                final_z_m=z,
            )
            return
        if ex.lag_s == 0.0 and rate == 1.0:
            k = min(max(round(tau / ex.timestep_s), 0), len(ex.setpoints) - 1)
            ex.ctrl[:] = ex.setpoints[k]
        else:
            ex.ctrl[:] = _setpoint_between(ex.setpoints, tau / ex.timestep_s)
        if rate != 1.0:
            ex.ctrl[3:] *= rate  # velocity feed-forward along the slowed clock

    def run_until_idle(self, arm: ArmId, *, max_s: float = RUN_MAX_S) -> TrajectoryDone:
        """Step until the arm's motion is done (bounded); return its report."""
        steps = int(max_s / self.model.opt.timestep)
        for _ in range(steps):
            if not self.busy(arm):
                break
            self.step()
        stall = self.take_stall(arm)
        if stall is not None:
            raise Refused("stalled", stall)
        done = self.take_done(arm)
        if done is None:
            raise Refused("timeout", f"arm {arm} did not finish within {max_s} s")
        return done

    def run_trajectory(self, traj: ArmTrajectory) -> TrajectoryDone:
        """Start a trajectory and step until it is done."""
        self.start_trajectory(traj)
        return self.run_until_idle(traj.arm, max_s=traj.points[-1].t_s + RUN_MARGIN_S)

    # --- camera ----------------------------------------------------------------------------------

    def render(self) -> np.ndarray:
        """One camera frame: HxW uint8 (gray) or HxWx3 (rgb), row 0 at the top (rank 8)."""
        cam = self.camera
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, cam.height_px, cam.width_px)
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.look.shadow_maps
        if self._bake is not None:
            self._bake.update(self.model, self.data, self._renderer)
        hl = self.model.vis.headlight
        if cam.lighting_jitter > 0:
            k = 1.0 + float(self._rng.uniform(-cam.lighting_jitter, cam.lighting_jitter))
            hl.ambient[:] = self._base_headlight[0] * k
            hl.diffuse[:] = self._base_headlight[1] * k
            self.model.light_ambient[:] = self._base_lights[0] * k
            self.model.light_diffuse[:] = self._base_lights[1] * k
        self._renderer.update_scene(self.data, "overhead")
        rgb: np.ndarray = self._renderer.render()
        img: np.ndarray = rgb.astype(np.float32) if cam.rgb else luma(rgb)
        if cam.noise_std > 0:
            img = img + self._rng.normal(0.0, cam.noise_std, img.shape).astype(np.float32)
        out: np.ndarray = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return out

    def close(self) -> None:
        """Free the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
