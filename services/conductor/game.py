"""The game as the conductor keeps it: rules, piece bookkeeping, PGN, resume state. Pure.

The board here advances only on a move that vision confirmed; `pieces` maps squares to physical
piece names (for teleports and picks), `tray_used` counts filled discard slots per arm, and
`reserve_used` the promotion pieces taken.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

import chess
import chess.pgn

from services.common import geometry as g
from services.common.chess_moves import anatomy
from services.common.pieces import assign_pieces, placement_of, tray_arm_for

STATE_VERSION = 1


class MoveInputError(ValueError):
    """A typed move that cannot be played; the text says why."""


def parse_move(board: chess.Board, text: str) -> chess.Move:
    """A legal move from SAN or UCI text, or MoveInputError naming the problem."""
    text = text.strip()
    if not text:
        raise MoveInputError("empty input: type a move in SAN (Nf3) or UCI (g1f3)")
    try:
        move = chess.Move.from_uci(text.lower())
    except ValueError:
        move = None
    if move is not None:
        if move in board.legal_moves:
            return move
        raise MoveInputError(f"{text} is not legal here; legal moves: {_legal_list(board)}")
    try:
        return board.parse_san(text)
    except chess.IllegalMoveError:
        raise MoveInputError(f"{text} is not legal here; legal moves: {_legal_list(board)}"
                             ) from None
    except chess.AmbiguousMoveError:
        raise MoveInputError(f"{text} is ambiguous: say which piece (e.g. Nbd2)") from None
    except ValueError:
        raise MoveInputError(f"cannot read {text!r} as a move (SAN like Nf3, UCI like g1f3)"
                             ) from None


def _legal_list(board: chess.Board) -> str:
    return " ".join(sorted(board.san(m) for m in board.legal_moves))


def termination(board: chess.Board) -> tuple[str, str] | None:
    """(result, termination) when the game is over by rule, else None.

    Automatic endings only (FIDE): checkmate, stalemate, insufficient material, the 75-move
    rule and fivefold repetition; nobody claims a 50-move or threefold draw.
    """
    outcome = board.outcome(claim_draw=False)
    if outcome is None:
        return None
    names = {
        chess.Termination.CHECKMATE: "checkmate",
        chess.Termination.STALEMATE: "stalemate",
        chess.Termination.INSUFFICIENT_MATERIAL: "insufficient_material",
        chess.Termination.SEVENTYFIVE_MOVES: "seventyfive_moves",
        chess.Termination.FIVEFOLD_REPETITION: "fivefold_repetition",
    }
    return outcome.result(), names.get(outcome.termination, outcome.termination.name.lower())


@dataclass
class Teleport:
    """One piece moved by the sim's "hand"."""

    piece: str
    space: str


@dataclass
class GameRecord:
    """Everything needed to continue a game after a crash (saved as state.json)."""

    start_fen: str
    moves_uci: list[str] = field(default_factory=list)
    pieces: dict[str, str] = field(default_factory=dict)
    """Square -> physical piece name."""
    tray_used: dict[str, int] = field(default_factory=lambda: {"w": 0, "b": 0})
    """Arm -> filled discard slots."""
    reserve_used: list[str] = field(default_factory=list)
    plies: list[dict[str, Any]] = field(default_factory=list)
    """report.json ply records, one per played ply."""
    pending_uci: str | None = None
    """A move being executed when the state was written (write-ahead for resume)."""
    options: dict[str, Any] = field(default_factory=dict)
    result: str = "*"
    termination: str | None = None
    faults: list[str] = field(default_factory=list)
    """Faults outside any ply (resume, resync)."""
    state_version: int = STATE_VERSION

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> GameRecord:
        raw = json.loads(text)
        if raw.get("state_version") != STATE_VERSION:
            raise ValueError(f"state_version {raw.get('state_version')!r} is not {STATE_VERSION}")
        return cls(**raw)


class Game:
    """Rules and bookkeeping of one game. Advances only through `advance`."""

    def __init__(self, record: GameRecord):
        self.record = record
        self.board = chess.Board(record.start_fen)
        for uci in record.moves_uci:
            self.board.push_uci(uci)

    @classmethod
    def new(cls, start_fen: str = chess.STARTING_FEN, options: dict[str, Any] | None = None
            ) -> Game:
        """A fresh game from a position whose pieces were placed by the sim's reset rule."""
        board = chess.Board(start_fen)
        status = board.status()
        if status != chess.STATUS_VALID:
            problems = ", ".join(f.name.lower().replace("_", " ") for f in chess.Status
                                 if f and f in status and f.name)
            raise ValueError(f"start FEN {start_fen!r} is not a valid position: {problems}")
        pieces = assign_pieces(placement_of(start_fen))
        used = set(pieces.values())
        tray = {"w": 0, "b": 0}
        for name in g.START_PIECES:
            if name not in used:
                tray[tray_arm_for(name)] += 1
        record = GameRecord(start_fen=board.fen(), pieces=pieces, tray_used=tray,
                            reserve_used=[n for n in g.RESERVE_PIECES if n in used],
                            options=dict(options or {}))
        return cls(record)

    @property
    def ply(self) -> int:
        return len(self.record.moves_uci)

    @property
    def fen(self) -> str:
        return self.board.fen()

    def over(self) -> tuple[str, str] | None:
        return termination(self.board)

    def next_reserve(self, color: str, piece_type: str) -> str:
        """The next unused reserve piece of a type; ValueError when the reserve is exhausted."""
        for name, (c, k) in g.RESERVE_PIECES.items():
            if (c, k) == (color, piece_type) and name not in self.record.reserve_used:
                return name
        raise ValueError(f"the {color} reserve has no {piece_type} left for this promotion")

    def robot_plan_inputs(self, move: chess.Move) -> tuple[int, str | None]:
        """(discard slot, reserve piece) the planner needs for the mover's arm."""
        facts = anatomy(self.board, move)
        arm = g.ARM_OF_COLOR[facts.color]
        reserve = self.next_reserve(facts.color, facts.promotion) if facts.promotion else None
        return self.record.tray_used[arm], reserve

    def hand_teleports(self, move: chess.Move) -> list[Teleport]:
        """What a human hand does for a move, as sim teleports (captures to `off` first)."""
        facts = anatomy(self.board, move)
        pieces = self.record.pieces
        out: list[Teleport] = []
        if facts.captured_square:
            out.append(Teleport(pieces[facts.captured_square], "off"))
        mover = pieces[facts.from_square]
        if facts.promotion:
            out.append(Teleport(mover, "off"))
            out.append(Teleport(self.next_reserve(facts.color, facts.promotion), facts.to_square))
        else:
            out.append(Teleport(mover, facts.to_square))
        if facts.rook_from_square and facts.rook_to_square:
            out.append(Teleport(pieces[facts.rook_from_square], facts.rook_to_square))
        return out

    def advance(self, move: chess.Move, *, by_robot: bool) -> None:
        """Play a confirmed move: board, piece map, trays, reserve."""
        facts = anatomy(self.board, move)
        rec = self.record
        pieces = rec.pieces
        mover_arm = g.ARM_OF_COLOR[facts.color]
        if facts.captured_square:
            victim = pieces.pop(facts.captured_square)
            rec.tray_used[mover_arm if by_robot else tray_arm_for(victim)] += 1
        mover = pieces.pop(facts.from_square)
        if facts.promotion:
            rec.tray_used[mover_arm if by_robot else tray_arm_for(mover)] += 1
            new_piece = self.next_reserve(facts.color, facts.promotion)
            rec.reserve_used.append(new_piece)
            pieces[facts.to_square] = new_piece
        else:
            pieces[facts.to_square] = mover
        if facts.rook_from_square and facts.rook_to_square:
            pieces[facts.rook_to_square] = pieces.pop(facts.rook_from_square)
        self.board.push(move)
        rec.moves_uci.append(move.uci())
        rec.pending_uci = None

    def pgn(self, headers: dict[str, str] | None = None) -> str:
        """The game so far as PGN (with a FEN header when it did not start from the start)."""
        game = chess.pgn.Game()
        start = chess.Board(self.record.start_fen)
        if self.record.start_fen != chess.STARTING_FEN:
            game.setup(start)
        for key, value in (headers or {}).items():
            game.headers[key] = value
        node: chess.pgn.GameNode = game
        for uci in self.record.moves_uci:
            node = node.add_variation(chess.Move.from_uci(uci))
        game.headers["Result"] = self.record.result
        return str(game) + "\n"
