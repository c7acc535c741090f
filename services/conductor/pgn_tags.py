"""What the PGN says about a game: its tag pairs, the robots' names, the Termination text of
an ending by rule or by an option. Pure."""

from __future__ import annotations

import chess

from schemas.messages import COLORS, Color, GameOptions
from services.conductor.clock import parse_time_control
from services.conductor.game import Game
from services.conductor.options import (
    actor_of,
    engine_of,
    skill_emulated,
    skill_of,
    time_control_of,
)


def robot_name(opts: GameOptions, color: Color) -> str:
    """A robot side's PGN name: the engine and its skill, or the PGN it replays."""
    if opts.pgn_moves is not None:
        return "ChessBot robot (moves of --pgn-in)"
    engine = engine_of(opts, color) or "UCI engine"
    skill = skill_of(opts, color)
    strength = (
        "full strength"
        if skill is None or skill >= 20
        else (f"skill {skill}" + (" emulated" if skill_emulated(opts, color) else ""))
    )
    return f"ChessBot robot ({engine}, {strength})"


def headers_for(game: Game) -> dict[str, str]:
    """The PGN tag pairs: the Seven Tag Roster, then the program's (Result, PlyCount and
    Termination come from the game itself)."""
    opts = game.record.options
    headers = {
        "Event": "ChessBot game",
        "Site": opts.site or "ChessBot MuJoCo sim",
        "Date": opts.date,
        "Round": "-",
    }
    for color in COLORS:
        headers[color.capitalize()] = (
            "Human" if actor_of(opts, color) == "human" else robot_name(opts, color)
        )
    for color in COLORS:
        headers[f"{color.capitalize()}Type"] = (
            "human" if actor_of(opts, color) == "human" else "program"
        )
    white, black = time_control_of(opts, "white"), time_control_of(opts, "black")
    if white or black:
        # One TimeControl for both sides; a per-side clock of each is its own tag.
        same = white == black
        headers["TimeControl"] = parse_time_control(white).pgn() if same and white else "?"
        if not same:
            for name, text in (("White", white), ("Black", black)):
                headers[f"{name}TimeControl"] = parse_time_control(text).pgn() if text else "-"
    headers["Cell"] = opts.cell or "paper"
    if opts.cell_file:
        headers["CellFile"] = opts.cell_file
    return headers


def engines_of(game: Game) -> dict[str, str]:
    """Each robot side's engine and strength, as the PGN names it."""
    opts = game.record.options
    return {c: robot_name(opts, c) for c in COLORS if actor_of(opts, c) != "human"}


def end_text(game: Game, termination: str) -> str:
    """The PGN Termination of an ending by rule or by an option."""
    opts = game.record.options
    if termination == "checkmate":
        loser = "White" if game.board.turn == chess.WHITE else "Black"
        return f"{loser} checkmated"
    if termination == "max_plies":
        return f"stopped after {game.ply} plies (--max-plies); unfinished"
    if termination == "pgn_end":
        why = opts.pgn_termination or "its moves ran out"
        return f"the --pgn-in game ended here: {why} ({opts.pgn_result})"
    return termination.replace("_", " ")


def finish(game: Game, result: str, termination: str, text: str | None = None) -> None:
    """Write the game's end into its record: result, termination token and text."""
    rec = game.record
    rec.result, rec.termination = result, termination
    rec.termination_text = text or end_text(game, termination)
