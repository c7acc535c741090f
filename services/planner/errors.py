"""The one exception the planner core raises: a refusal with a machine-readable code."""

from __future__ import annotations


class PlanError(ValueError):
    """A request the planner refuses; `code` becomes the ErrorReply code on the bus.

    Codes: invalid_fen, illegal_move, bad_reserve, tray_full, unreachable, joint_velocity,
    clearance, other_arm, trajectory; repositions: bad_request, bad_reposition,
    outside_workspace.
    """

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        """Machine-readable reason."""
        self.message = message
        """Human-readable reason naming what was wrong."""
