"""Verify and repair: vision's reading of each ply's move, and what is done when the board does
not show it or a piece stands off its square's centre.

A detection that disagrees with what was executed makes the loop re-read the whole board; if
the board does not show the executed move the game stops with a fault: it never advances on a
wrong board. A piece vision sees more than RECENTRE_MM off its square's centre is put back on
the centre by an arm (planner repositions), then checked. A robot move whose piece ended on
another square (dropped mid-carry, upright), or stayed on its own (the magnet missed it), is
re-placed where the move says it belongs, then checked; a piece still where it stood is sought
about there, within the grip radius of where it may be; so is a robot capture's victim still
on its square after its own plan (lift_victim), before the capturing piece comes down on it.
A human move whose board is wrong (a piece left between squares) asks the human to put it
right. Anything else stops the game with one line naming the squares; the move stays pending
in the persisted state, so `--resume` after a human fixed the board goes on from there.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import replace

import chess

from schemas.messages import (
    Actor,
    ArmId,
    DetectMoveReply,
    Image,
    PiecePoses,
    PlanRequest,
    ReadBoardReply,
    Reposition,
)
from services.common import geometry as g
from services.common.cell import MagnetSpec
from services.common.chess_moves import victim_gone
from services.common.physical_moves import targets_xy
from services.conductor.game import Game
from services.conductor.ports import GameFault, HandSeen, HumanInput, Ports
from services.conductor.safety import moved_before_finished

RECENTRE_MM = 4.0
"""A piece farther than this from its square's centre is re-centred by an arm after the ply."""
MAX_RECENTRES = 4
"""Re-centres per ply at most (each is a motion and a check): every loop bounded."""
HUMAN_FIX_TRIES = 3
"""Times a human is asked to put the board right before the game stops."""
SEARCH_REACH = 0.75
"""A piece the magnet left where it stood (its axis beyond the grip radius of where the arm
sought it) is sought again this many grip radii away, in SEARCH_TURNS directions: from eight
directions at 0.75 radii, a piece up to 1.6 radii off lies within one radius of one of them."""
SEARCH_TURNS = (0, 4, 2, 6, 1, 5, 3, 7)
"""The directions sought in (eighths of a turn from the board's +x): each next one the farthest
from those tried."""


class BoardCheck:
    """Verifies each ply's move from the camera and puts the board right, through the ports."""

    def __init__(
        self,
        ports: Ports,
        geo: g.Geometry = g.PAPER,
        humans: frozenset[chess.Color] = frozenset(),
        grip_radius_m: float = MagnetSpec().grip_radius_m,
    ):
        self.ports = ports
        self.geo = geo
        """The cell's geometry: square centres for re-placing."""
        self.grip_radius_m = grip_radius_m
        """The cell's magnet grip radius: how far a piece the arm missed is sought."""
        self.humans = humans
        """The sides a person plays."""
        self.hand_seen: HandSeen | None = None
        """Whether the workspace monitor saw a hand in this ply (None: nothing asks)."""
        self.ask_human: HumanInput | None = None
        """Asks the human to put a wrong board right (None: a human's wrong board stops)."""

    def verify(
        self, game: Game, move: chess.Move, expected: chess.Board, before: Image, after: Image
    ) -> tuple[DetectMoveReply, ReadBoardReply | None, list[str], float]:
        """Vision's reading of the move; where it disagrees with what was made, a fault and a
        full board read against the expected position. Returns the detection, that read (None
        when the detection agreed), the ply's faults so far and the detection's milliseconds."""
        ports = self.ports
        fen = game.board.fen()
        t = time.perf_counter()
        try:
            detection = ports.detect(fen, before, after)
            vision_ms = (time.perf_counter() - t) * 1000.0
        finally:
            # Recorded once vision has answered (or failed to): the report's vision round trip
            # is vision's own.
            ports.record_vision_inputs(fen, before, after)
        faults = ports.notes()
        if detection.move_uci == move.uci():
            return detection, None, faults, vision_ms
        seen = detection.move_uci or "no legal move"
        squares = ", ".join(detection.desync_squares) or "none named"
        faults.append(
            f"detection: vision read {seen} (confidence "
            f"{detection.confidence:.2f}; {detection.reason or 'no reason'}; "
            f"squares {squares}) but {move.uci()} was executed"
        )
        return detection, ports.read_board(after, expected.fen()), faults, vision_ms

    def repair(
        self,
        game: Game,
        move: chess.Move,
        expected: chess.Board,
        detection: DetectMoveReply,
        reread: ReadBoardReply | None,
        after: Image,
        actor: Actor,
        faults: list[str],
    ) -> Image:
        """Put the board right after verify: a board that does not show the move is repaired
        or stops the game (GameFault); pieces far off centre are re-centred. Returns the
        latest image of the board."""
        offsets = detection.off_centre_xy_m
        if reread is not None:
            if reread.matches_expected:
                faults.append("resync: a full board read matches the executed move")
            else:
                what = f"ply {game.ply + 1} ({game.board.san(move)})"
                if actor == "robot":
                    reread, after = self._replace_dropped(
                        game, move, expected, reread, what, detection, faults
                    )
                else:
                    reread, after = self._ask_human(
                        game, move, expected, reread, what, detection, faults
                    )
            offsets = reread.off_centre_xy_m
        return self._recentre(game, move, expected, offsets, actor, faults) or after

    def _replace_dropped(
        self,
        game: Game,
        move: chess.Move,
        expected: chess.Board,
        read: ReadBoardReply,
        what: str,
        detection: DetectMoveReply,
        faults: list[str],
    ) -> tuple[ReadBoardReply, Image]:
        """The board does not show the robot's move: re-place its dropped piece; GameFault
        naming the squares when that is not what happened or does not work (or when a person
        moved one of their pieces before the robot finished: they put it back)."""
        if self._hand_may_have_moved(game.board.turn):
            early = moved_before_finished(read.placement, expected, game.board.turn)
            if early is not None:
                raise GameFault(f"{what}: {early}")
        found = misplaced_piece(read, expected, move)
        if found is not None:
            seen_on, belongs_on = found
            dx, dy = read.off_centre_xy_m.get(seen_on, (0.0, 0.0))[:2]
            cx, cy = self.geo.square_center(seen_on)
            name = game_after(game, move).record.pieces.get(belongs_on, "the piece")
            for tries, (sx, sy) in enumerate(self._search_offsets(), start=1):
                self._reposition(
                    game,
                    move,
                    expected,
                    "robot",
                    Reposition(square=belongs_on, x_m=cx + dx + sx, y_m=cy + dy + sy),
                )
                image = self.ports.image()
                check = self.ports.read_board(image, expected.fen())
                if check.matches_expected:
                    stayed = chess.parse_square(seen_on) == move.from_square
                    why = "missed?" if stayed else "dropped?"
                    sought = f", gripped at pick {tries}" if tries > 1 else ""
                    faults.append(
                        f"repaired: {name} of {move.uci()} lay on {seen_on} instead "
                        f"of {belongs_on} ({why}); re-placed on {belongs_on}{sought}"
                    )
                    return check, image
                read = check
                if misplaced_piece(check, expected, move) != found:
                    break  # the board changed otherwise: no more picks on a guess
        raise GameFault(board_fault(what, read, detection))

    def lift_victim(
        self, game: Game, move: chess.Move, victim: PlanRequest, faults: list[str]
    ) -> tuple[float, float]:
        """After a robot capture's first plan (`victim`: its victim to the tray): the camera's
        check that the victim left its square before the capturing piece comes down on it.
        One still there (the magnet missed a piece standing beyond its grip radius, whose
        offset vision may not measure) is sought about where it stands, as a missed mover
        is, until the check shows the square empty. Returns the seeking's motion (robot s)
        and wall s; GameFault naming the square when the picks run out or the board changes
        otherwise (the board is then as before the move, which stays pending)."""
        square, without = victim_gone(game.board, move)
        read = self.ports.read_board(self.ports.image(), without.fen(), (square,))
        if square not in read.mismatched_squares:
            return 0.0, 0.0
        first = read
        dx, dy = read.off_centre_xy_m.get(square, (0.0, 0.0))[:2]
        cx, cy = self.geo.square_center(square)
        offsets = self._search_offsets()[0 if (dx, dy) != (0.0, 0.0) else 1 :]
        motion_s, t = 0.0, time.perf_counter()
        for tries, (sx, sy) in enumerate(offsets, start=2):
            plan = self.ports.plan(replace(victim, victim_xy_m=(cx + dx + sx, cy + dy + sy)))
            motion_s += self.ports.execute(plan.trajectory)
            read = self.ports.read_board(self.ports.image(), without.fen(), (square,))
            if square not in read.mismatched_squares:
                name = game.record.pieces.get(square, "the piece")
                faults.append(
                    f"repaired: {name} on {square}, captured by {move.uci()}, stayed on its "
                    f"square (missed?); lifted to the tray at pick {tries}"
                )
                return motion_s, time.perf_counter() - t
            if read.mismatched_squares != first.mismatched_squares:
                break  # the board changed otherwise: no more picks on a guess
        raise GameFault(
            f"ply {game.ply + 1} ({game.board.san(move)}): the victim on {square} was not "
            f"lifted to the tray in {tries} picks; squares "
            f"{', '.join(read.mismatched_squares)} differ; game stopped without advancing"
        )

    def _search_offsets(self) -> list[tuple[float, float]]:
        """Where a misplaced piece is picked, about where vision saw it: there first, then
        about it (SEARCH_REACH, SEARCH_TURNS) while the magnet lifts nothing, since a piece
        whose offset vision does not measure may stand beyond the grip radius of its square's
        centre (each release adds its scatter to where the last grip held it)."""
        r = SEARCH_REACH * self.grip_radius_m
        return [(0.0, 0.0)] + [
            (r * math.cos(k * math.pi / 4), r * math.sin(k * math.pi / 4)) for k in SEARCH_TURNS
        ]

    def _hand_may_have_moved(self, mover: chess.Color) -> bool:
        """Whether a person's hand may have moved the other side's piece in the mover's ply:
        the workspace monitor saw one, or, where no monitor watched, the other side is a
        person's. Otherwise the arm knocked it, and the arm re-places it."""
        seen = self.hand_seen() if self.hand_seen is not None else None
        if seen is None:
            return (not mover) in self.humans
        return seen

    def _ask_human(
        self,
        game: Game,
        move: chess.Move,
        expected: chess.Board,
        read: ReadBoardReply,
        what: str,
        detection: DetectMoveReply,
        faults: list[str],
    ) -> tuple[ReadBoardReply, Image]:
        """The board does not show the human's move: ask the human to put it right, a few
        times; GameFault naming the squares when it stays wrong."""
        ask = self.ask_human
        for _ in range(HUMAN_FIX_TRIES if ask is not None else 0):
            assert ask is not None
            prompt = (
                f"{board_fault(what, read, detection, stopped=False)}: put the pieces "
                "right and press Enter (or type stop): "
            )
            try:
                text = ask(game.board, prompt)
            except EOFError:
                break
            if text.strip().lower() == "stop":
                break
            image = self.ports.image()
            read = self.ports.read_board(image, expected.fen())
            if read.matches_expected:
                faults.append(f"human fixed the board after {move.uci()}; a full read matches it")
                return read, image
        raise GameFault(board_fault(what, read, detection))

    def _reposition(
        self, game: Game, move: chess.Move, expected: chess.Board, actor: Actor, fix: Reposition
    ) -> None:
        """Plan and execute one reposition in the position after `move` (`expected`), by the
        arm on the square's half of the board (both reach every square)."""
        arm: ArmId = "w" if fix.square[1] in "1234" else "b"
        slots = game_after(game, move, by_robot=actor == "robot").record.tray_used
        plan = self.ports.plan(
            PlanRequest(
                fen=expected.fen(),
                move_uci="",
                discard_slot=slots[arm],
                repositions=(fix,),
                arm=arm,
            )
        )
        self.ports.execute(plan.trajectory)

    def _recentre(
        self,
        game: Game,
        move: chess.Move,
        expected: chess.Board,
        offsets: dict[str, tuple[float, ...]],
        actor: Actor,
        faults: list[str],
    ) -> Image | None:
        """Re-centre every piece standing more than RECENTRE_MM off; returns the last check
        image (None when nothing was done). GameFault if a check shows a wrong board."""
        far = sorted(
            (sq for sq, d in offsets.items() if math.hypot(d[0], d[1]) * 1e3 > RECENTRE_MM),
            key=lambda sq: -math.hypot(*offsets[sq][:2]),
        )
        if not far:
            return None
        names = game_after(game, move).record.pieces
        image: Image | None = None
        for sq in far[:MAX_RECENTRES]:
            dx, dy = offsets[sq][:2]
            cx, cy = self.geo.square_center(sq)
            self._reposition(
                game, move, expected, actor, Reposition(square=sq, x_m=cx + dx, y_m=cy + dy)
            )
            image = self.ports.image()
            check = self.ports.read_board(image, expected.fen())
            if not check.matches_expected:
                raise GameFault(
                    f"ply {game.ply + 1}: re-centring the piece on {sq} left "
                    f"a wrong board; squares {', '.join(check.mismatched_squares)} "
                    "differ; game stopped without advancing"
                )
            now = check.off_centre_mm.get(sq, 0.0)
            mm = math.hypot(dx, dy) * 1e3
            faults.append(
                f"repaired: {names.get(sq, 'the piece')} on {sq} was {mm:.1f} mm off "
                f"centre; re-centred" + (f" (still {now:.1f} mm off)" if now > RECENTRE_MM else "")
            )
        return image


def board_fault(
    what: str, read: ReadBoardReply, detection: DetectMoveReply, *, stopped: bool = True
) -> str:
    """The one line naming the squares where the board does not show the move."""
    text = (
        f"{what}: the board does not show the move; squares "
        f"{', '.join(read.mismatched_squares)} differ"
    )
    if detection.desync_squares:
        text += f" (vision saw changes at {', '.join(detection.desync_squares)})"
    if stopped:
        text += (
            "; game stopped without advancing (a piece fallen or standing between "
            "squares? put it right, then --resume)"
        )
    return text


def game_after(game: Game, move: chess.Move, *, by_robot: bool = True) -> Game:
    """A copy of the game with `move` played (piece names, trays); the game is unchanged."""
    trial = Game(copy.deepcopy(game.record))
    trial.advance(move, by_robot=by_robot)
    return trial


def misplaced_piece(
    read: ReadBoardReply, expected: chess.Board, move: chess.Move | None = None
) -> tuple[str, str] | None:
    """(square seen on, square it belongs on) when the read board differs from the expected one
    by exactly one piece standing on the wrong square, else None. The piece is matched by its
    colour: the type vision gives a piece where none should be is a blind read. With the
    robot's `move` (not a promotion, whose pawn goes to the tray): also when only its origin
    differs, still showing a piece of the mover's colour, and its destination is one the
    read could not check (an oblique camera's square hidden behind nearer pieces): the magnet
    missed the mover."""
    seen = chess.Board(None)
    try:
        seen.set_board_fen(read.placement)
    except ValueError:
        return None
    if move is not None and move.promotion is None:
        origin, dest = chess.square_name(move.from_square), chess.square_name(move.to_square)
        left = seen.piece_at(move.from_square)
        mover = expected.piece_at(move.to_square)
        if (
            read.mismatched_squares == (origin,)
            and left is not None
            and mover is not None
            and left.color == mover.color
        ):
            return origin, dest
    if len(read.mismatched_squares) != 2:
        return None
    a, b = (chess.parse_square(s) for s in read.mismatched_squares)
    for on, home in ((a, b), (b, a)):
        piece, belongs = seen.piece_at(on), expected.piece_at(home)
        if (
            piece is not None
            and belongs is not None
            and belongs.color == piece.color
            and seen.piece_at(home) is None
            and expected.piece_at(on) is None
        ):
            return chess.square_name(on), chess.square_name(home)
    return None


def ply_targets(
    game: Game, move: chess.Move, *, by_robot: bool, geo: g.Geometry = g.PAPER
) -> dict[str, tuple[float, float]]:
    """Where each piece a ply moves should end up (square centre or tray slot centre)."""
    return targets_xy(game.carries(move, by_robot=by_robot), geo)


def placement_errors_mm(
    truth: PiecePoses | None, targets: dict[str, tuple[float, float]]
) -> dict[str, float]:
    """Ground-truth distance of each moved piece from its target; {} without ground truth."""
    if truth is None:
        return {}
    poses = {p.piece: p for p in truth.poses}
    return {
        name: round(math.hypot(poses[name].x_m - x, poses[name].y_m - y) * 1000.0, 3)
        for name, (x, y) in targets.items()
        if name in poses
    }
