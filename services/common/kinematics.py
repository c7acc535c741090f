"""SCARA forward and inverse kinematics: analytic two-link planar arm plus a vertical quill.

Pure functions of ArmSpec; the sim checks commands with them and the planner runs them on
every trajectory sample. One elbow branch (ArmSpec.elbow_sign) everywhere, so a straight
Cartesian path never flips the elbow mid-way. Unreachable targets raise; nothing is clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.common.geometry import ArmSpec


class Unreachable(ValueError):
    """A target the arm cannot reach; the text says why (distance, joint limit, height)."""


@dataclass(frozen=True)
class Joints:
    """A SCARA joint configuration."""

    shoulder_rad: float
    """Shoulder angle relative to the arm's forward direction."""
    elbow_rad: float
    """Elbow angle relative to the upper link."""
    quill_m: float
    """Tip height above the board surface."""


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def forward(spec: ArmSpec, joints: Joints) -> tuple[float, float, float]:
    """Tip position (x, y, z) in the board frame."""
    a1 = spec.base_yaw_rad + joints.shoulder_rad
    a2 = a1 + joints.elbow_rad
    bx, by = spec.base_xy_m
    x = bx + spec.upper_link_m * math.cos(a1) + spec.fore_link_m * math.cos(a2)
    y = by + spec.upper_link_m * math.sin(a1) + spec.fore_link_m * math.sin(a2)
    return (x, y, joints.quill_m)


def forward_many(spec: ArmSpec, joints: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """forward() of every row of an (n, 3) shoulder, elbow, quill array: (n, 3) x, y, z."""
    a1 = spec.base_yaw_rad + joints[:, 0]
    a2 = a1 + joints[:, 1]
    bx, by = spec.base_xy_m
    out: npt.NDArray[np.float64] = np.stack(
        [
            bx + spec.upper_link_m * np.cos(a1) + spec.fore_link_m * np.cos(a2),
            by + spec.upper_link_m * np.sin(a1) + spec.fore_link_m * np.sin(a2),
            joints[:, 2],
        ],
        axis=1,
    )
    return out


def elbow_xy(spec: ArmSpec, joints: Joints) -> tuple[float, float]:
    """Elbow position (x, y): where the two links meet."""
    a1 = spec.base_yaw_rad + joints.shoulder_rad
    bx, by = spec.base_xy_m
    return (bx + spec.upper_link_m * math.cos(a1), by + spec.upper_link_m * math.sin(a1))


def inverse(spec: ArmSpec, x_m: float, y_m: float, z_m: float) -> Joints:
    """Joint angles that put the tip at (x, y, z), on the arm's elbow branch.

    Raises Unreachable naming the violated bound: horizontal reach, a joint limit or the quill's
    height range (z below 0 is below the board surface).
    """
    for name, value in (("x", x_m), ("y", y_m), ("z", z_m)):
        if not math.isfinite(value):
            raise Unreachable(f"arm {spec.arm}: target {name} is not a finite number")
    lo_z, hi_z = spec.quill_range_m
    if z_m < lo_z - 1e-9:
        raise Unreachable(f"arm {spec.arm}: z {z_m:.4f} m is below the board surface")
    if z_m > hi_z + 1e-9:
        raise Unreachable(f"arm {spec.arm}: z {z_m:.4f} m is above the quill's reach {hi_z} m")
    bx, by = spec.base_xy_m
    dx, dy = x_m - bx, y_m - by
    d2 = dx * dx + dy * dy
    l1, l2 = spec.upper_link_m, spec.fore_link_m
    c2 = (d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if c2 > 1 + 1e-12 or c2 < -1 - 1e-12:
        raise Unreachable(
            f"arm {spec.arm}: ({x_m:.3f}, {y_m:.3f}) is {math.sqrt(d2):.3f} m from the shoulder, "
            f"outside the reach {abs(l1 - l2):.3f}..{l1 + l2:.3f} m"
        )
    q2 = spec.elbow_sign * math.acos(max(-1.0, min(1.0, c2)))
    q1 = _wrap(
        math.atan2(dy, dx)
        - spec.base_yaw_rad
        - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    )
    joints = Joints(q1, q2, z_m)
    check_limits(spec, joints)
    return joints


def inverse_many(spec: ArmSpec, xyz_m: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """inverse() of every row of an (n, 3) array at once: (n, 3) shoulder, elbow, quill. The
    first row inverse() would refuse raises the same Unreachable."""
    bx, by = spec.base_xy_m
    dx, dy = xyz_m[:, 0] - bx, xyz_m[:, 1] - by
    l1, l2 = spec.upper_link_m, spec.fore_link_m
    c2 = (dx * dx + dy * dy - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    with np.errstate(invalid="ignore"):
        q2 = spec.elbow_sign * np.arccos(np.clip(c2, -1.0, 1.0))
        q1 = (
            np.arctan2(dy, dx)
            - spec.base_yaw_rad
            - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
            + math.pi
        ) % (2 * math.pi) - math.pi
    z = xyz_m[:, 2]
    ok = np.isfinite(xyz_m).all(axis=1) & (np.abs(c2) <= 1 + 1e-12)
    for values, (lo, hi) in (
        (q1, spec.shoulder_range_rad),
        (q2, spec.elbow_range_rad),
        (z, spec.quill_range_m),
    ):
        ok &= (values >= lo - 1e-9) & (values <= hi + 1e-9)
    if not ok.all():
        bad = int(np.argmin(ok))
        inverse(spec, *(float(v) for v in xyz_m[bad]))  # raises, naming the bound
    out: npt.NDArray[np.float64] = np.stack([q1, q2, z], axis=1)
    return out


def check_limits(spec: ArmSpec, joints: Joints) -> None:
    """Raise Unreachable when a joint is outside its range."""
    for name, value, (lo, hi) in (
        ("shoulder", joints.shoulder_rad, spec.shoulder_range_rad),
        ("elbow", joints.elbow_rad, spec.elbow_range_rad),
        ("quill", joints.quill_m, spec.quill_range_m),
    ):
        if not lo - 1e-9 <= value <= hi + 1e-9:
            raise Unreachable(
                f"arm {spec.arm}: {name} {value:.4f} is outside its limits [{lo}, {hi}]"
            )


def reachable(spec: ArmSpec, x_m: float, y_m: float, z_m: float) -> bool:
    """True when inverse() would succeed."""
    try:
        inverse(spec, x_m, y_m, z_m)
    except Unreachable:
        return False
    return True
