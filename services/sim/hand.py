"""A spectator's hand: a kinematic forearm, palm and fingers of capsules that reach over the
board and out again, moving nothing (issue 23, `--intrusions`).

The hand is a MuJoCo mocap body, so it follows the pose it is given whatever it meets. Its
geoms collide only with the arms' parts (contype/conaffinity bit 2: never with pieces or the
board), with a near-zero contact stiffness on both sides: a contact is listed in MuJoCo's
contact list, where the safety bench counts it, and pushes nothing. The camera sees it.

`Reach` is the pure part: a minimum-jerk reach from beside the board (outside the vision
camera's view, inside the monitor sensor's) to a point short of the target square, a dwell,
the same way back, advanced step by step. A person sees a robot that stands in the way and
stops short of it (`KEEPOUT_M`), waiting out the dwell there; a robot that moves into the
hand is not foreseen. That is the case the monitor is for: with it off, the arm runs into the
hand. `HandBody` writes the pose into the model and reads
the contacts and distances between the hand and the arms (ground truth: for reports, the
bench and the person's own eyes, never for the monitor).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from schemas.messages import ArmId
from services.common import geometry as g

HAND_BIT = 2
"""contype/conaffinity bit shared by the hand and the arms' parts only."""
CONTACT_SOLREF = "-0.0001 -0.0001"
"""Direct stiffness and damping of a hand-arm contact (next to nothing) ..."""
CONTACT_SOLIMP = "0.0001 0.0001 0.001 0.5 2"
"""... and its impedance (next to nothing: with MuJoCo's default 0.9 a contact still cancels
nine tenths of the arm's acceleration into the hand, tens of newtons). Listed, no push."""
SKIN_RGB = (0.80, 0.62, 0.52)
PARK_XYZ_M = (0.0, -1.6, 0.4)
"""Where the hand waits, outside every camera's view (the monitor's wide one included)."""
HOVER_Z_M = 0.15
"""The fingers' height over the board while reaching: above the tallest piece (king 9.6 cm)
with room, at the height the quill passes through (so a hand meets a moving arm)."""
STANDOFF_M = 0.0
"""The fingertips stop this far short of the target square's centre: right over it, where the
quill comes down."""
START_R_M = 0.45
"""The reach starts at rest this far from the board centre: outside the vision camera's view,
inside the monitor's (which sees it from the reach's first frame)."""
KEEPOUT_M = 0.06
"""A person's hand stops this far from a robot arm that stands still in its way."""
ARM_STILL_RAD_S = 0.05
"""An arm whose joints all move slower than this (rad/s, m/s) stands still."""
FOREARM_M = 0.26
FINGER_M = 0.075


def hand_mjcf() -> str:
    """The hand's mocap body (fingertips at its origin, forearm along its -x) and its class
    defaults, for the cell's worldbody."""
    rgba = f"{SKIN_RGB[0]} {SKIN_RGB[1]} {SKIN_RGB[2]} 1"
    common = (
        f'contype="0" conaffinity="{HAND_BIT}" group="1" rgba="{rgba}" '
        f'solref="{CONTACT_SOLREF}" solimp="{CONTACT_SOLIMP}"'
    )
    fingers = "\n      ".join(
        f'<geom name="hand_finger{i}" type="capsule" size="0.009" {common} '
        f'fromto="{-FINGER_M} {y:.4f} 0.005 -0.004 {y:.4f} 0"/>'
        for i, y in enumerate((-0.027, -0.009, 0.009, 0.027))
    )
    x0 = -FINGER_M - 0.075
    px, py, pz = PARK_XYZ_M
    return f"""<body name="hand" mocap="true" pos="{px} {py} {pz}">
      <geom name="hand_palm" type="box" size="0.038 0.042 0.014"
            pos="{-FINGER_M - 0.035} 0 0.01" {common}/>
      <geom name="hand_thumb" type="capsule" size="0.011" {common}
            fromto="{-FINGER_M - 0.04} -0.045 0.01 {-FINGER_M + 0.01} -0.055 0.0"/>
      {fingers}
      <geom name="hand_forearm" type="capsule" size="0.03" {common}
            fromto="{x0} 0 0.015 {x0 - FOREARM_M} 0 0.06"/>
    </body>"""


def _smooth(u: float) -> float:
    """Minimum-jerk progress 0..1."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10 - 15 * u + 6 * u * u)


@dataclass
class Reach:
    """One reach in and out: from `start` to `stop` (fingertips) in reach_s, dwell_s there,
    back in reach_s; the hand points along the reach. `advance` moves it on by a time step;
    a blocked hand (an arm standing in its way) holds where it is on the way in and, once it
    has waited dwell_s, goes back from there."""

    start_s: float
    """Sim time the reach begins."""
    start_xyz_m: tuple[float, float, float]
    stop_xyz_m: tuple[float, float, float]
    reach_s: float
    dwell_s: float
    phase: str = "wait"
    """wait (before start_s), in, dwell, out, done."""
    clock_s: float = 0.0
    """Time spent in the phase (the way in: time actually moving)."""
    waited_s: float = 0.0
    """Time held at the keep-out, or dwelling."""
    u: float = 0.0
    """Progress along start -> stop (0..1)."""
    u_out: float = 1.0
    """Progress where the way out began."""

    def advance(self, t_s: float, dt_s: float, *, blocked: bool = False) -> None:
        """Move on to sim time t_s (dt_s after the last call)."""
        if self.phase == "wait":
            if t_s < self.start_s:
                return
            self.phase = "in"
        if self.phase == "in":
            self._go_in(dt_s, blocked)
        elif self.phase == "dwell":
            self.waited_s += dt_s
            if self.waited_s >= self.dwell_s:
                self.phase, self.clock_s, self.u_out = "out", 0.0, 1.0
        elif self.phase == "out":
            self.clock_s += dt_s
            self.u = self.u_out * (1.0 - _smooth(self.clock_s / self.reach_s))
            if self.clock_s >= self.reach_s:
                self.phase, self.u = "done", 0.0

    def _go_in(self, dt_s: float, blocked: bool) -> None:
        """The way in; held at the keep-out while blocked, given up after the dwell time."""
        if blocked:
            self.waited_s += dt_s
            if self.waited_s >= self.dwell_s:
                self.phase, self.clock_s, self.u_out = "out", 0.0, self.u
            return
        self.clock_s += dt_s
        self.u = _smooth(self.clock_s / self.reach_s)
        if self.clock_s >= self.reach_s:
            self.phase, self.u = "dwell", 1.0

    @property
    def inward(self) -> bool:
        """On the way in (where a standing arm blocks it)."""
        return self.phase == "in"

    @property
    def yaw_rad(self) -> float:
        """Heading of the fingers (from start toward stop)."""
        return math.atan2(
            self.stop_xyz_m[1] - self.start_xyz_m[1], self.stop_xyz_m[0] - self.start_xyz_m[0]
        )

    def position(self) -> tuple[float, float, float] | None:
        """Fingertips now; None before the reach and after it (parked)."""
        if self.phase in ("wait", "done"):
            return None
        a, b, u = self.start_xyz_m, self.stop_xyz_m, self.u
        return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2]))


def reach_for(square: str, start_s: float, rng: np.random.Generator, arm: str) -> Reach:
    """A spectator's reach toward a square across the files, at human speed (0.5-0.9 s each
    way, a dwell of 0.3-1.2 s), seeded by `rng`. It comes from the side away from the moving
    `arm`'s tray and rest pose (white's east, black's west), as when the monitor could not see
    the trays, so that the safety bench's figures compare across runs."""
    x, y = g.square_center(square)
    side = -1.0 if arm == "w" else 1.0
    start = (side * START_R_M, y + float(rng.uniform(-0.05, 0.05)), HOVER_Z_M + 0.03)
    stop = (x + side * STANDOFF_M, y, HOVER_Z_M)
    return Reach(
        start_s=start_s,
        start_xyz_m=start,
        stop_xyz_m=stop,
        reach_s=float(rng.uniform(0.5, 0.9)),
        dwell_s=float(rng.uniform(0.3, 1.2)),
    )


def early_reach_for(
    square: str, start_s: float, rng: np.random.Generator, human_side: float
) -> Reach:
    """The early mover (the Moscow case): the human reaches from their side of the board
    (`human_side` -1: white's, y < 0; +1: black's) for a piece on `square`, at human speed,
    before the robot has finished; over the pieces at the quill's height, like a spectator's
    reach, and out again when it has waited (it stops short of an arm that stands)."""
    x, y = g.square_center(square)
    start = (x + float(rng.uniform(-0.08, 0.08)), human_side * START_R_M, HOVER_Z_M + 0.03)
    return Reach(
        start_s=start_s,
        start_xyz_m=start,
        stop_xyz_m=(x, y, HOVER_Z_M),
        reach_s=float(rng.uniform(0.5, 0.9)),
        dwell_s=float(rng.uniform(0.3, 1.2)),
    )


class HandBody:
    """The hand in a compiled cell: its pose, and its contacts with and distance to the arms."""

    def __init__(self, model: mujoco.MjModel):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self.mocap = int(model.body_mocapid[body])
        self.geoms = np.flatnonzero(model.geom_bodyid == body)
        arm_bodies = [
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"arm_{a}_{p}")
            for a in g.ARMS
            for p in ("upper", "fore", "quill")
        ]
        self.arm_geoms = np.flatnonzero(
            np.isin(model.geom_bodyid, arm_bodies) & (model.geom_contype & HAND_BIT != 0)
        )
        per_arm = {a: arm_bodies[3 * i : 3 * i + 3] for i, a in enumerate(g.ARMS)}
        self.geoms_of_arm: dict[ArmId, np.ndarray] = {
            a: self.arm_geoms[np.isin(model.geom_bodyid[self.arm_geoms], bodies)]
            for a, bodies in per_arm.items()
        }
        """Each arm's geoms that the hand can meet (a person stops short of one that stands)."""
        self._model = model
        self._bits = (
            model.geom_conaffinity[self.geoms].copy(),
            model.geom_contype[self.arm_geoms].copy(),
            model.body_conaffinity[body],
            model.body_contype.copy(),
        )
        self._bodies = np.unique(model.geom_bodyid[self.arm_geoms])
        self._hand_body = body
        self._collide(False)
        self.reach: Reach | Carry | None = None
        self.blocked = False
        """An arm stands within KEEPOUT_M of the hand: a person's hand waits."""
        self.carried: str | None = None
        """The piece a Carry moves (World writes its pose while the fingers hold it)."""
        self.contacts = 0
        """Physics steps with a hand-arm contact in MuJoCo's contact list, since reset."""
        self.least_m = math.inf
        """Least distance between a hand geom and an arm geom seen, since reset."""

    def _collide(self, on: bool) -> None:
        """The hand's and the arms' contact bits, on only while a reach is out: a geom that
        could collide costs every physics step (MuJoCo's broadphase), about 15 % of a game's
        sim speed."""
        m = self._model
        hand_aff, arm_type, body_aff, body_type = self._bits
        m.geom_conaffinity[self.geoms] = hand_aff if on else 0
        m.geom_contype[self.arm_geoms] = arm_type if on else 0
        m.body_conaffinity[self._hand_body] = body_aff if on else 0
        m.body_contype[self._bodies] = body_type[self._bodies] if on else 0

    def start(self, reach: Reach | Carry) -> None:
        """Send the hand on a reach (its contacts with the arms count from now)."""
        self.reach = reach
        self.blocked = False
        self._collide(True)

    def active(self) -> bool:
        """The hand is out of its parking place."""
        return self.reach is not None and self.reach.position() is not None

    def place(self, data: mujoco.MjData, t_s: float, dt_s: float) -> None:
        """Move the hand on by a time step (parked outside its reach); a finished reach is
        forgotten."""
        if self.reach is not None:
            self.reach.advance(t_s, dt_s, blocked=self.blocked)
        pos = self.reach.position() if self.reach is not None else None
        if pos is None:
            data.mocap_pos[self.mocap] = PARK_XYZ_M
            if self.reach is not None and self.reach.phase == "done":
                self.stop()
            return
        assert self.reach is not None
        yaw = self.reach.yaw_rad
        data.mocap_pos[self.mocap] = pos
        data.mocap_quat[self.mocap] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))

    def stop(self) -> None:
        """Park the hand for good (its reach is over, or never came)."""
        self.reach = None
        self.blocked = False
        self._collide(False)

    def count_contacts(self, data: mujoco.MjData) -> int:
        """Hand-arm contacts in the contact list now (added to `contacts` when any)."""
        n = data.ncon
        if n == 0:
            return 0
        pairs = data.contact.geom[:n]
        hit = int(
            np.count_nonzero(
                np.isin(pairs, self.geoms).any(axis=1) & np.isin(pairs, self.arm_geoms).any(axis=1)
            )
        )
        if hit:
            self.contacts += 1
        return hit

    def arms_within(
        self, model: mujoco.MjModel, data: mujoco.MjData, within_m: float
    ) -> list[ArmId]:
        """The arms with a part within `within_m` of the hand now (not folded into
        `least_m`: for the person's own eyes)."""
        return [
            arm
            for arm, geoms in self.geoms_of_arm.items()
            if any(
                mujoco.mj_geomDistance(model, data, h, a, within_m, None) < within_m
                for h in self.geoms.tolist()
                for a in geoms.tolist()
            )
        ]

    def distance_m(
        self, model: mujoco.MjModel, data: mujoco.MjData, within_m: float = 0.5
    ) -> float:
        """Least distance between the hand and any arm part now (within_m when farther);
        folded into `least_m`."""
        best = within_m
        for h in self.geoms.tolist():
            for a in self.arm_geoms.tolist():
                best = min(best, float(mujoco.mj_geomDistance(model, data, h, a, best, None)))
        self.least_m = min(self.least_m, best)
        return best


CARRY_CLEAR_M = 0.03
"""A carried piece's foot passes this high above the tallest piece (the king)."""
PUT_DOWN_M = 0.002
"""The hand lets go of a piece with its foot this high above the surface."""
HUMAN_SCATTER_M = 0.002
"""Where a person puts a piece down: Gaussian, this sigma per axis (clipped at 3 sigma)."""


@dataclass
class Carry:
    """A person's move of one piece: in from their side, down onto the piece, grip, up over
    the others, across, down, let go, out again; minimum-jerk segments at human speed.
    `advance` moves it on; `carrying` says whether the piece is in the fingers now."""

    start_s: float
    points: list[tuple[float, float, float]]
    """Fingertip waypoints: start, above the piece, on it, above it, above the target, on the
    target, above it, start."""
    durations_s: list[float]
    """One a segment between points."""
    grip_after: int = 2
    """The piece is gripped on reaching this point ..."""
    release_after: int = 5
    """... and let go on reaching this one."""
    phase: str = "wait"
    segment: int = 0
    clock_s: float = 0.0
    held: bool = False
    """The fingers had the piece at the last step (World: let go once they open)."""

    @property
    def yaw_rad(self) -> float:
        """Heading of the fingers: from where the arm came in (the start) toward the fingers
        now, so the forearm trails back toward the person, as an arm pivots at its elbow. A
        forearm held at the first heading swept over the tray beside the board, under the
        robot arm resting above it."""
        (x0, y0, _), (x1, y1, _) = self.points[0], self.position() or self.points[1]
        if math.hypot(x1 - x0, y1 - y0) < 0.05:
            x1, y1, _ = self.points[1]
        return math.atan2(y1 - y0, x1 - x0)

    @property
    def carrying(self) -> bool:
        """The piece is in the fingers."""
        return self.phase == "moving" and self.grip_after <= self.segment < self.release_after

    def advance(self, t_s: float, dt_s: float, *, blocked: bool = False) -> None:
        """Move on to sim time t_s (a person's own move is never blocked)."""
        del blocked
        if self.phase == "wait":
            if t_s < self.start_s:
                return
            self.phase = "moving"
        if self.phase != "moving":
            return
        self.clock_s += dt_s
        while self.phase == "moving" and self.clock_s >= self.durations_s[self.segment]:
            self.clock_s -= self.durations_s[self.segment]
            self.segment += 1
            if self.segment == len(self.durations_s):
                self.phase = "done"

    @property
    def inward(self) -> bool:
        """Never blocked by an arm (the robot is not moving during a person's move)."""
        return False

    def position(self) -> tuple[float, float, float] | None:
        """Fingertips now; None before the move and after it."""
        if self.phase != "moving":
            return None
        a, b = self.points[self.segment], self.points[self.segment + 1]
        u = _smooth(self.clock_s / self.durations_s[self.segment])
        return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2]))

    @property
    def end_s(self) -> float:
        """When the hand is out again (without waits)."""
        return self.start_s + sum(self.durations_s)


def carry_for(
    piece_xy: tuple[float, float],
    piece_height_m: float,
    target_xy: tuple[float, float],
    start_s: float,
    human_side: float,
    rng: np.random.Generator,
) -> Carry:
    """A person's move of a piece from `piece_xy` to `target_xy` (already scattered), reached
    from their side of the board (`human_side` -1: white's, y < 0; +1: black's): 1.5-4 s in
    all with a hesitation before it, seeded by `rng`. A piece taken off the board is carried
    to the tray only as high as the tray's pieces need (never a king), under the quill of the
    robot arm that rests above the tray."""
    tallest = max(p.height_m for p in g.PIECES.values())
    carry_z = tallest + CARRY_CLEAR_M + piece_height_m
    (px, py), (tx, ty) = piece_xy, target_xy
    top = piece_height_m
    on_board = max(abs(tx), abs(ty)) < 4 * g.SQUARE_M
    captured = max(p.height_m for name, p in g.PIECES.items() if name != "king")
    target_z = carry_z if on_board else captured + CARRY_CLEAR_M + piece_height_m
    start = (px + float(rng.uniform(-0.08, 0.08)), human_side * START_R_M, carry_z + 0.03)
    points = [
        start,
        (px, py, carry_z),
        (px, py, top),
        (px, py, carry_z),
        (tx, ty, target_z),
        (tx, ty, top + PUT_DOWN_M),
        (tx, ty, target_z),
        start,
    ]
    lengths = [math.dist(a, b) for a, b in itertools.pairwise(points)]
    total = float(rng.uniform(1.5, 4.0))
    hesitation = float(rng.uniform(0.0, 0.3)) * total
    moving = total - hesitation
    weights = [0.08 + d for d in lengths]
    durations = [moving * w / sum(weights) for w in weights]
    return Carry(start_s=start_s + hesitation, points=points, durations_s=durations)
