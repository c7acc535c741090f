"""A game's options (GameOptions) read per side: what the conductor asks of them by colour."""

from __future__ import annotations

from dataclasses import replace

from schemas.messages import Actor, Color, GameOptions


def actor_of(opts: GameOptions, color: Color) -> Actor:
    """Who plays `color`: a robot or a human."""
    return opts.white if color == "white" else opts.black


def engine_of(opts: GameOptions, color: Color) -> str:
    """The engine that played `color` ("" until its first move)."""
    return opts.engine_white if color == "white" else opts.engine_black


def skill_of(opts: GameOptions, color: Color) -> int | None:
    """`color`'s skill level (None: full strength)."""
    return opts.skill_white if color == "white" else opts.skill_black


def skill_emulated(opts: GameOptions, color: Color) -> bool:
    """Whether the solver emulated `color`'s skill."""
    return opts.skill_emulated_white if color == "white" else opts.skill_emulated_black


def time_control_of(opts: GameOptions, color: Color) -> str | None:
    """`color`'s clock as `BASE+INC` seconds (None: no clock)."""
    return opts.time_control_white if color == "white" else opts.time_control_black


def with_engine(opts: GameOptions, color: Color, name: str, emulated: bool) -> GameOptions:
    """The options once `color`'s engine answered: its name (kept when it gave none) and
    whether its skill was emulated."""
    if color == "white":
        return replace(opts, engine_white=name or opts.engine_white, skill_emulated_white=emulated)
    return replace(opts, engine_black=name or opts.engine_black, skill_emulated_black=emulated)
