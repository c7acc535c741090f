"""Bringing the robot's board and the persisted game together: at set-up, on --resume and
after a restarted robot, each checked by a full board read before the game goes on."""

from __future__ import annotations

import math

import chess

from schemas.messages import Image, PlyRecord
from services.common import geometry as g
from services.common.chess_moves import color_name, victim_gone
from services.common.pieces import assign_pieces, placement_of
from services.conductor.adapter import BusPorts
from services.conductor.console import printed, progress_line
from services.conductor.game import Game
from services.conductor.loop import NO_TIME
from services.conductor.options import actor_of
from services.conductor.ports import GameFault
from services.conductor.repair import placement_errors_mm, ply_targets


def verify_board(ports: BusPorts, fen: str, *, what: str) -> Image:
    """Vision reads the whole board; GameFault naming the squares unless it shows the position
    `fen`. Returns the image it read."""
    image = ports.image()
    read = ports.read_board(image, fen)
    if not read.matches_expected:
        raise GameFault(
            f"{what}: the camera does not show the expected position; squares "
            f"{', '.join(read.mismatched_squares)} differ"
        )
    return image


PARK_TOLERANCE_M = 0.005
"""An arm's tip farther than this from its rest point is brought home before the game goes on."""


def park_arms(ports: BusPorts, game: Game, geo: g.Geometry) -> None:
    """Bring home an arm a stop left away from rest (a hand that stayed halted it mid-move):
    every plan starts at rest, and the robot refuses a motion that does not start where the
    arm is. Straight up to the rest height first, clear of every piece, then across."""
    for arm in g.ARM_IDS:
        tip = ports.arm_tip(arm)
        rest = geo.arms[arm].rest_xyz_m
        if tip is None or math.dist(tip, rest) <= PARK_TOLERANCE_M:
            continue
        ports.move_to(arm, (tip[0], tip[1], rest[2]))
        ports.move_to(arm, rest)
        game.record.faults.append(
            f"resume: arm {arm} stood at ({tip[0]:.3f}, {tip[1]:.3f}, {tip[2]:.3f}) m, away "
            "from rest; brought home"
        )


def resume(ports: BusPorts, game: Game, geo: g.Geometry = g.PAPER) -> None:
    """Bring the robot's arms home and its board and the persisted game together, or stop
    with a reason."""
    rec = game.record
    park_arms(ports, game, geo)
    read = ports.read_board(ports.image(), game.fen)
    if read.matches_expected:
        if rec.pending_uci:
            rec.faults.append(
                f"resume: pending move {rec.pending_uci} was not executed; it is played again"
            )
        rec.pending_uci = None
        return
    if rec.pending_uci:
        after = game.board.copy()
        after.push_uci(rec.pending_uci)
        read_after = ports.read_board(ports.image(), after.fen())
        if read_after.matches_expected:
            complete_pending(ports, game, geo)
            return
        if finish_capture(ports, game, after):
            complete_pending(ports, game, geo, CAPTURE_FINISHED)
            return
    # A fresh robot (restarted sim): set the persisted position up and check it.
    ports.reset(game.fen)
    rec.pieces = assign_pieces(placement_of(game.fen))
    fresh = Game.new(game.fen)
    rec.tray_used, rec.reserve_used = fresh.record.tray_used, fresh.record.reserve_used
    rec.pending_uci = None
    rec.faults.append(
        f"resume: the robot's board did not match (squares "
        f"{', '.join(read.mismatched_squares)}); set up the persisted position"
    )
    verify_board(ports, game.fen, what="resume")


CAPTURE_FINISHED = (
    "resume: the crash came between the capture's two plans (its victim already in the tray); "
    "the rest of the move was executed and a full board read confirms it"
)


def finish_capture(ports: BusPorts, game: Game, after: chess.Board) -> bool:
    """Whether the pending move is a robot capture that stopped between its two plans (the
    board shows the position with only its victim gone) and now, its rest executed, shows
    the position after it. False, touching nothing, when the board is not that."""
    rec = game.record
    move = chess.Move.from_uci(rec.pending_uci or "")
    board = game.board
    if actor_of(rec.options, color_name(board.turn)) != "robot" or not board.is_capture(move):
        return False
    _, without = victim_gone(board, move)
    if not ports.read_board(ports.image(), without.fen()).matches_expected:
        return False
    rest = game.plan_requests(move)[-1]
    ports.execute(ports.plan(rest).trajectory)
    verify_board(ports, after.fen(), what=f"resume: the rest of {move.uci()}")
    return True


def complete_pending(
    ports: BusPorts,
    game: Game,
    geo: g.Geometry = g.PAPER,
    fault: str = "resume: executed before the crash; confirmed by a full board read",
) -> None:
    """The crash came after the pending move was executed: confirm it from a full read."""
    rec = game.record
    move = chess.Move.from_uci(rec.pending_uci or "")
    board = game.board
    color = color_name(board.turn)
    actor = actor_of(rec.options, color)
    san = board.san(move)
    targets = ply_targets(game, move, by_robot=actor == "robot", geo=geo)
    errors = placement_errors_mm(ports.truth(), targets)
    game.advance(move, by_robot=actor == "robot")
    rec.plies.append(
        PlyRecord(
            ply=game.ply,
            color=color,
            actor=actor,
            move_uci=move.uci(),
            san=san,
            detected_uci=None,
            detection_ok=None,
            detection_confidence=None,
            confirmed_by="board_read",
            fen_after=game.fen,
            timing=NO_TIME,
            placement_error_mm=errors,
            clock_s=rec.clocks_s.get(color),  # the time it took before the crash is not known
            faults=(fault,),
        )
    )
    printed(progress_line(rec.plies[-1]))
