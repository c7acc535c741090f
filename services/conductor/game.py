"""The game as the conductor keeps it: rules, piece bookkeeping, PGN, resume state. Pure.

The board here advances only on a move that vision confirmed; `pieces` maps squares to physical
piece names (for teleports and picks), `tray_used` counts filled discard slots per arm, and
`reserve_used` the promotion pieces taken.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import chess
import chess.pgn

from schemas.codec import MessageError
from schemas.messages import (
    COLORS,
    Color,
    GameOptions,
    GameRecordFile,
    PieceType,
    PlanRequest,
    PlyRecord,
)
from services.common import geometry as g
from services.common.chess_moves import anatomy
from services.common.physical_moves import Carry, apply_carries, carries, teleport_space
from services.common.pieces import assign_pieces, placement_of, start_trays

STATE_VERSION = 2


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
        if not move:
            raise MoveInputError(
                f"{text} is a null move (a pass), which the rules do not "
                f"allow; legal moves: {_legal_list(board)}"
            )
        if move in board.legal_moves:
            return move
        raise MoveInputError(f"{text} is not legal here; legal moves: {_legal_list(board)}")
    try:
        move = board.parse_san(text)
    except chess.IllegalMoveError:
        raise MoveInputError(
            f"{text} is not legal here; legal moves: {_legal_list(board)}"
        ) from None
    except chess.AmbiguousMoveError:
        raise MoveInputError(f"{text} is ambiguous: say which piece (e.g. Nbd2)") from None
    except ValueError:
        raise MoveInputError(
            f"cannot read {text!r} as a move (SAN like Nf3, UCI like g1f3)"
        ) from None
    if not move:  # python-chess reads "--", "Z0", "0000", "@@@@" as a null move
        raise MoveInputError(
            f"{text} is a null move (a pass), which the rules do not allow; "
            f"legal moves: {_legal_list(board)}"
        )
    return move


def _legal_list(board: chess.Board) -> str:
    return " ".join(sorted(board.san(m) for m in board.legal_moves))


def claimable_draw(board: chess.Board) -> str | None:
    """The rule a draw claim rests on in this position, or None: the position has occurred
    three times (threefold repetition), or fifty moves passed without capture or pawn move."""
    if board.is_repetition(3):
        return "threefold_repetition"
    if board.halfmove_clock >= 100:
        return "fifty_moves"
    return None


def why_no_draw(board: chess.Board) -> str:
    """Why a draw claim is refused here (for the human)."""

    def key(b: chess.Board) -> tuple[str, bool, int, int | None]:
        return (
            b.board_fen(),
            b.turn,
            b.castling_rights,
            b.ep_square if b.has_legal_en_passant() else None,
        )

    seen, wanted, trial = 0, key(board), board.copy()
    while True:
        seen += key(trial) == wanted
        if not trial.move_stack:
            break
        trial.pop()
    return (
        f"this position has occurred {seen} time(s), a claim needs 3; "
        f"{board.halfmove_clock // 2} of 50 moves without a capture or pawn move"
    )


def board_diagram(board: chess.Board, pov: chess.Color) -> str:
    """The board from `pov`'s side in Unicode, with coordinates, the last move and check."""
    ranks = range(7, -1, -1) if pov == chess.WHITE else range(8)
    files = list(range(8)) if pov == chess.WHITE else list(range(7, -1, -1))
    lines = []
    for r in ranks:
        cells = []
        for f in files:
            piece = board.piece_at(chess.square(f, r))
            cells.append(piece.unicode_symbol() if piece else (" " if (f + r) % 2 else "·"))
        lines.append(f"{r + 1} " + " ".join(cells))
    lines.append("  " + " ".join(chess.FILE_NAMES[f] for f in files))
    if board.move_stack:
        before = board.copy()
        last = before.pop()
        san = before.san(last)
        mover = "White" if board.turn == chess.BLACK else "Black"
        lines.append(f"last move: {mover} {san} ({last.uci()})")
    if board.is_check():
        lines.append(f"{'White' if board.turn == chess.WHITE else 'Black'} is in check")
    return "\n".join(lines)


PGN_TERMINATIONS = (
    "abandoned",
    "adjudication",
    "death",
    "emergency",
    "normal",
    "rules infraction",
    "time forfeit",
    "unterminated",
)
"""The PGN standard's Termination values (section 9.8.1)."""
TIME_ENDINGS = ("time_forfeit", "timeout_vs_insufficient_material")


def pgn_termination(termination: str | None, result: str, source: str = "") -> str:
    """The PGN Termination tag for report.json's `termination` token: `time forfeit` for a
    flag fall, `unterminated` for a game that did not end (--max-plies, a stop), the --pgn-in
    game's own value where it is a standard one, else `normal` (the rules ended it: mate,
    stalemate, a draw by rule or claim, resignation)."""
    if termination in TIME_ENDINGS:
        return "time forfeit"
    if termination is None or termination == "max_plies" or result == "*":
        return "unterminated"
    if termination == "pgn_end":
        return source.lower() if source.lower() in PGN_TERMINATIONS else "normal"
    return "normal"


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


class RowTexts:
    """Each ply row's indented JSON text, kept while the row is the same object: rows are
    frozen, so the game's saves (twice a ply) encode only the rows that are new or replaced."""

    def __init__(self) -> None:
        self._texts: list[tuple[PlyRecord, str]] = []

    def missing(self, plies: Sequence[PlyRecord]) -> list[int]:
        """Indices of the rows without a kept text."""
        kept = self._texts
        return [i for i, p in enumerate(plies) if i >= len(kept) or kept[i][0] is not p]

    def texts(self, plies: Sequence[PlyRecord], new: dict[int, str]) -> list[str]:
        """The texts of all rows, `new` filling those `missing` named (and kept from now)."""
        kept = self._texts[: len(plies)]
        for i, text in sorted(new.items()):
            if i < len(kept):
                kept[i] = (plies[i], text)
            else:
                kept.append((plies[i], text))
        self._texts = kept
        return [text for _, text in kept]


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
    plies: list[PlyRecord] = field(default_factory=list)
    """report.json ply records, one per played ply."""
    pending_uci: str | None = None
    """A move being executed when the state was written (write-ahead for resume)."""
    options: GameOptions = field(default_factory=GameOptions)
    result: str = "*"
    termination: str | None = None
    faults: list[str] = field(default_factory=list)
    """Faults outside any ply (resume, resync)."""
    termination_text: str = ""
    """Why the game ended, for a reader (the comment on the PGN result)."""
    clocks_s: dict[Color, float] = field(default_factory=dict)
    """Colour -> what its clock holds between plies (only the sides with a time control)."""
    state_version: int = STATE_VERSION
    state_rows: RowTexts = field(default_factory=RowTexts, compare=False, repr=False)
    """The ply rows' state.json texts (`to_json`); not part of the state."""

    def to_message(self, plies: Sequence[PlyRecord] | None = None) -> GameRecordFile:
        """The typed state.json message (with `plies` instead of the record's, if given)."""
        return GameRecordFile(
            state_version=self.state_version,
            start_fen=self.start_fen,
            moves_uci=tuple(self.moves_uci),
            pieces=dict(self.pieces),
            tray_used=dict(self.tray_used),
            reserve_used=tuple(self.reserve_used),
            plies=tuple(self.plies if plies is None else plies),
            pending_uci=self.pending_uci,
            options=self.options,
            result=self.result,
            termination=self.termination,
            termination_text=self.termination_text,
            faults=tuple(self.faults),
            clocks_s={color: left for color, left in self.clocks_s.items()},
        )

    def to_json(self) -> str:
        """state.json: `to_message()` as indented JSON. Each ply row's text is kept while the
        row is unchanged (`state_rows`), so a save does not cost more as the game grows."""
        missing = self.state_rows.missing(self.plies)
        raw = json.loads(self.to_message([self.plies[i] for i in missing]).to_json())
        new = {i: json.dumps(row, indent=1) for i, row in zip(missing, raw["plies"], strict=True)}
        return with_plies({**raw, "plies": []}, self.state_rows.texts(self.plies, new))

    @classmethod
    def from_json(cls, text: str) -> GameRecord:
        """A record from state.json text; MessageError naming the first wrong field."""
        msg = GameRecordFile.from_json(text)
        if msg.state_version != STATE_VERSION:
            raise MessageError(f"state_version {msg.state_version} is not {STATE_VERSION}")
        record = cls(
            start_fen=msg.start_fen,
            moves_uci=list(msg.moves_uci),
            pieces=dict(msg.pieces),
            tray_used=dict(msg.tray_used),
            reserve_used=list(msg.reserve_used),
            plies=list(msg.plies),
            pending_uci=msg.pending_uci,
            options=msg.options,
            result=msg.result,
            termination=msg.termination,
            faults=list(msg.faults),
            termination_text=msg.termination_text,
            clocks_s={color: msg.clocks_s[color] for color in COLORS if color in msg.clocks_s},
        )
        if set(msg.clocks_s) - set(COLORS):
            raise MessageError(
                f"clocks_s: {', '.join(sorted(set(msg.clocks_s) - set(COLORS)))} "
                "is not a colour (white, black)"
            )
        check_record(record)
        return record


def with_plies(head: dict[str, Any], rows: list[str]) -> str:
    """`json.dumps(head, indent=1)` + newline, with head's top-level `plies` (an empty list in
    `head`) made of `rows`, each a row's own `json.dumps(row, indent=1)`: the same text as
    dumping the whole, from row texts a caller can keep between saves."""
    out = json.dumps(head, indent=1)
    empty = '\n "plies": []'
    if out.count(empty) != 1:
        raise ValueError("with_plies: head needs exactly one top-level empty plies list")
    plies = "[\n" + ",\n".join("  " + r.replace("\n", "\n  ") for r in rows) + "\n ]"
    return out.replace(empty, '\n "plies": ' + (plies if rows else "[]"), 1) + "\n"


def check_record(rec: GameRecord) -> None:
    """MessageError naming the field of a record whose content the rules do not allow."""
    try:
        board = chess.Board(rec.start_fen)
    except ValueError as exc:
        raise MessageError(f"start_fen {rec.start_fen!r}: {exc}") from None
    if board.status() != chess.STATUS_VALID:
        raise MessageError(f"start_fen {rec.start_fen!r} is not a valid position")
    for i, uci in enumerate(rec.moves_uci):
        try:
            board.push(board.parse_uci(uci))
        except ValueError:
            raise MessageError(f"moves_uci[{i}] {uci!r} is not a legal move there") from None
    if rec.pending_uci is not None:
        try:
            board.parse_uci(rec.pending_uci)
        except ValueError:
            raise MessageError(
                f"pending_uci {rec.pending_uci!r} is not a legal move in the saved position"
            ) from None
    occupied = {chess.square_name(sq) for sq in chess.SQUARES if board.piece_at(sq)}
    if set(rec.pieces) != occupied:
        wrong = sorted(set(rec.pieces) ^ occupied)
        raise MessageError(f"pieces: squares {', '.join(wrong)} disagree with the position")
    if set(rec.tray_used) != {"w", "b"} or min(rec.tray_used.values()) < 0:
        raise MessageError(f"tray_used {rec.tray_used}: want counts >= 0 for arms w and b")
    if rec.result not in ("1-0", "0-1", "1/2-1/2", "*"):
        raise MessageError(f"result {rec.result!r} is not a PGN result")


class Game:
    """Rules and bookkeeping of one game. Advances only through `advance`."""

    def __init__(self, record: GameRecord):
        self.record = record
        self.board = chess.Board(record.start_fen)
        for uci in record.moves_uci:
            self.board.push_uci(uci)

    @classmethod
    def new(cls, start_fen: str = chess.STARTING_FEN, options: GameOptions | None = None) -> Game:
        """A fresh game from a position whose pieces were placed by the sim's reset rule."""
        board = chess.Board(start_fen)
        status = board.status()
        if status != chess.STATUS_VALID:
            problems = ", ".join(
                f.name.lower().replace("_", " ")
                for f in chess.Status
                if f and f in status and f.name
            )
            raise ValueError(f"start FEN {start_fen!r} is not a valid position: {problems}")
        pieces = assign_pieces(placement_of(start_fen))
        used = set(pieces.values())
        tray = {arm: len(lacking) for arm, lacking in start_trays(pieces).items()}
        record = GameRecord(
            start_fen=board.fen(),
            pieces=pieces,
            tray_used=tray,
            reserve_used=[n for n in g.RESERVE_PIECES if n in used],
            options=options or GameOptions(),
        )
        return cls(record)

    @property
    def ply(self) -> int:
        return len(self.record.moves_uci)

    @property
    def fen(self) -> str:
        return self.board.fen()

    def over(self) -> tuple[str, str] | None:
        return termination(self.board)

    def next_reserve(self, color: Color, piece_type: PieceType) -> str:
        """The next unused reserve piece of a type; ValueError when the reserve is exhausted."""
        for name, (c, k) in g.RESERVE_PIECES.items():
            if (c, k) == (color, piece_type) and name not in self.record.reserve_used:
                return name
        raise ValueError(f"the {color} reserve has no {piece_type} left for this promotion")

    def robot_plan_inputs(self, move: chess.Move) -> tuple[int, str | None]:
        """(discard slot, reserve piece) the planner needs for the mover's arm."""
        facts = anatomy(self.board, move)
        arm = g.arm_of(facts.color)
        reserve = self.next_reserve(facts.color, facts.promotion) if facts.promotion else None
        return self.record.tray_used[arm], reserve

    def plan_requests(self, move: chess.Move) -> tuple[PlanRequest, ...]:
        """The plans a robot move is carried out in: one, or for a capture two (its victim to
        the tray, then the rest), so the camera can see the victim gone before the capturing
        piece is put down on its square (a victim the magnet missed is sought first)."""
        slot, reserve = self.robot_plan_inputs(move)
        whole = PlanRequest(
            fen=self.board.fen(), move_uci=move.uci(), discard_slot=slot, reserve_piece=reserve
        )
        if not self.board.is_capture(move):
            return (whole,)
        return replace(whole, part="victim"), replace(whole, part="rest")

    def carries(self, move: chess.Move, *, by_robot: bool) -> list[Carry]:
        """What the move physically moves from this position (services.common.physical_moves)."""
        facts = anatomy(self.board, move)
        reserve = self.next_reserve(facts.color, facts.promotion) if facts.promotion else None
        return carries(
            facts,
            pieces=self.record.pieces,
            tray_used=self.record.tray_used,
            reserve_piece=reserve,
            by_robot=by_robot,
        )

    def hand_teleports(self, move: chess.Move) -> list[Teleport]:
        """What a human hand does for a move, as sim teleports (captures to `off` first)."""
        return [
            Teleport(c.piece, teleport_space(c))
            for c in self.carries(move, by_robot=False)
            if c.piece is not None
        ]

    def advance(self, move: chess.Move, *, by_robot: bool) -> None:
        """Play a confirmed move: board, piece map, trays, reserve."""
        rec = self.record
        apply_carries(
            self.carries(move, by_robot=by_robot),
            pieces=rec.pieces,
            tray_used=rec.tray_used,
            reserve_used=rec.reserve_used,
        )
        self.board.push(move)
        rec.moves_uci.append(move.uci())
        rec.pending_uci = None

    def pgn(self, headers: dict[str, str] | None = None) -> str:
        """The game so far in PGN export format (lines of at most 80 characters), with a FEN
        header when it did not start from the start and PlyCount."""
        game = chess.pgn.Game()
        start = chess.Board(self.record.start_fen)
        if self.record.start_fen != chess.STARTING_FEN:
            game.setup(start)
        for key, value in (headers or {}).items():
            game.headers[key] = value
        clocks = {row.ply: row.clock_s for row in self.record.plies}
        node: chess.pgn.GameNode = game
        for ply, uci in enumerate(self.record.moves_uci, start=1):
            node = node.add_variation(chess.Move.from_uci(uci))
            clock = clocks.get(ply)
            if clock is not None:
                node.set_clock(float(int(clock)))  # %clk is whole seconds (h:mm:ss)
        rec = self.record
        game.headers["Result"] = rec.result
        game.headers["PlyCount"] = str(self.ply)
        game.headers["Termination"] = pgn_termination(
            rec.termination, rec.result, rec.options.pgn_termination
        )
        if rec.termination_text:  # the detail, as a comment on the result
            node.comments.append(rec.termination_text)
        return game.accept(chess.pgn.StringExporter(columns=80)) + "\n"
