"""The magnet behaves like one: a release scatters, a carry that accelerates too hard slips,
and the planner's carrying limits stay inside the slip limit (real MuJoCo, real plans)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import ArmId, ArmTrajectory
from services.common import geometry as g
from services.common.cell import PAPER_CELL
from services.planner import examples
from services.planner.config import (
    MotionLimits,
    PlannerConfig,
    check_slip,
    lateral_acceleration_bound_m_s2,
)
from services.sim.world import SimConfig, World

START_FEN = examples.START


def _dist_mm(world: World, piece: str, square: str) -> float:
    p = world.piece_pose(piece)
    return math.dist((p.x_m, p.y_m), g.square_center(square)) * 1e3


def test_release_scatter_has_the_cells_sigma_over_200_placements() -> None:
    sigma_mm = 1.5
    world = World(SimConfig(seed=7, release_scatter_mm=sigma_mm))
    world.reset(START_FEN)
    top = (*g.square_center("e2"), g.PIECES["pawn"].height_m)
    world.run_trajectory(examples.straight("w", world.tip_xyz("w"), top))
    offsets = []
    for _ in range(200):
        world.teleport("whitepawn5", "e2")
        assert world.set_magnet("w", True) == "whitepawn5"
        assert world.set_magnet("w", False) == "whitepawn5"
        p = world.piece_pose("whitepawn5")
        cx, cy = g.square_center("e2")
        offsets.append(((p.x_m - cx) * 1e3, (p.y_m - cy) * 1e3))
    d = np.array(offsets)
    # std of a 200-sample std is sigma / sqrt(400) = 5 %: 20 % is four of those.
    for axis in (0, 1):
        assert abs(float(d[:, axis].std()) - sigma_mm) < 0.2 * sigma_mm
        assert abs(float(d[:, axis].mean())) < 0.5
    again = World(SimConfig(seed=7, release_scatter_mm=sigma_mm))
    again.reset(START_FEN)
    again.run_trajectory(examples.straight("w", again.tip_xyz("w"), top))
    again.teleport("whitepawn5", "e2")
    again.set_magnet("w", True)
    again.set_magnet("w", False)
    p = again.piece_pose("whitepawn5")
    assert math.isclose((p.x_m - cx) * 1e3, offsets[0][0], abs_tol=1e-6)  # seeded


def test_no_scatter_by_default() -> None:
    world = World()
    world.reset(START_FEN)
    world.run_trajectory(examples.pick_place("w", "e2", "e4"))
    assert _dist_mm(world, "whitepawn5", "e4") < 0.1


def _carry_max_lateral_accel(
    world: World, arm: ArmId, traj_arm: ArmId, traj: ArmTrajectory
) -> float:
    """Run a trajectory; the largest lateral acceleration of the tip while it holds a piece
    (second difference of the tip's xy at the physics step)."""
    world.start_trajectory(traj)
    dt = world.model.opt.timestep
    xy: list[tuple[float, float]] = []
    worst = 0.0
    while world.busy(arm):
        world.step()
        if world.holding(arm) is None:
            xy = []
            continue
        xy.append(world.tip_xyz(arm)[:2])
        if len(xy) >= 3:
            (x0, y0), (x1, y1), (x2, y2) = xy[-3:]
            worst = max(worst, math.hypot(x2 - 2 * x1 + x0, y2 - 2 * y1 + y0) / dt**2)
    return worst


@pytest.mark.parametrize("case", ["quiet", "knight", "capture", "castle_w_king"])
def test_planned_carries_stay_inside_the_planners_lateral_bound(case: str) -> None:
    plan = examples.planned(case)
    world = World(SimConfig(slip_accel_m_s2=PAPER_CELL.magnet.slip_accel_m_s2))
    world.reset(examples.CASES[case].fen)
    worst = _carry_max_lateral_accel(
        world, plan.trajectory.arm, plan.trajectory.arm, plan.trajectory
    )
    bound = lateral_acceleration_bound_m_s2(examples.CONFIG.carrying)
    assert 0.5 < worst <= bound * 1.05, (worst, bound)
    assert not any("slipped" in f for f in world.fault_log)


def test_planner_limits_are_checked_against_the_slip_limit() -> None:
    check_slip(PlannerConfig(), PAPER_CELL.magnet.slip_accel_m_s2)
    fast = MotionLimits(max_velocity_m_s=0.3, max_acceleration_m_s2=4.0, max_jerk_m_s3=80.0)
    with pytest.raises(ValueError, match="carrying"):
        check_slip(PlannerConfig(carrying=fast), PAPER_CELL.magnet.slip_accel_m_s2)
    with pytest.raises(ValueError, match="point move"):
        check_slip(PlannerConfig(), 2.5)


def test_the_planner_refuses_to_start_with_carrying_limits_past_the_slip_limit(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from services.planner.__main__ import main

    with pytest.raises(SystemExit) as exc:
        main(["--carry-amax", "4"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "carrying acceleration 4.0 m/s^2 per axis" in err and "slip limit 4.0" in err


def test_a_carry_too_hard_for_the_magnet_slips() -> None:
    """Exceeded on purpose: the same pick/place (1.0 m/s^2 carry) with a 0.8 m/s^2 magnet
    slides the pawn under it and leaves it millimetres off; the cell's carries it exactly."""
    traj = examples.pick_place("w", "d2", "d4")
    held = World(SimConfig(slip_accel_m_s2=PAPER_CELL.magnet.slip_accel_m_s2))
    held.reset(START_FEN)
    held.run_trajectory(traj)
    assert _dist_mm(held, "whitepawn4", "d4") < 0.1
    assert held.fault_log == []
    weak = World(SimConfig(slip_accel_m_s2=0.8))
    weak.reset(START_FEN)
    weak.run_trajectory(traj)
    assert any("whitepawn4 slipped under the magnet" in f for f in weak.fault_log)
    off = _dist_mm(weak, "whitepawn4", "d4")
    assert off > 1.0, off
    assert weak.piece_pose("whitepawn4").square == "d4"
    assert [int(w.number) for w in weak.data.warning] == [0] * len(weak.data.warning)


def test_a_piece_that_slides_past_the_grip_falls() -> None:
    weak = World(SimConfig(slip_accel_m_s2=0.5))
    weak.reset(START_FEN)
    weak.run_trajectory(examples.pick_place("w", "d2", "d4"))
    assert any("slid off the magnet and fell" in f for f in weak.fault_log)
    assert weak.holding("w") is None
