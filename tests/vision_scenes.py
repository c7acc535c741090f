"""Sim scenes for the vision tests and bench: seeded random legal games played by teleports.

Each ply is done as a human hand would: a captured piece (the en-passant pawn too) goes `off`,
the mover goes to its square, a castling rook follows, a promoting pawn goes `off` and a reserve
piece of the new type is put on the square. Pieces that are put down can land up to
`max_offset_m` off their square's centre: the World has no option for that, so `place_off_centre`
edits the piece's free-joint qpos on world.model/world.data directly (then mj_forward).
Camera pose error, sensor noise and lighting changes use the sim's own CameraConfig options.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import chess
import mujoco
import numpy as np

from services.common import geometry as g
from services.common.chess_moves import PIECE_TYPE_NAMES
from services.sim import model as sim_model
from services.sim.world import SimConfig, World

PERTURBED_CAMERA = sim_model.CameraConfig(
    offset_xyz_m=(0.004, -0.003, 0.003),
    offset_rpy_rad=(math.radians(0.3), math.radians(-0.3), math.radians(1.0)),
    noise_std=3.0,
    lighting_jitter=0.12,
)
"""Camera 4-5 mm off, turned 1 degree about its axis and tilted 0.3 degree, noise 3 gray levels,
+-12 % light from frame to frame (so before and after images differ in lighting)."""


@dataclass
class Ply:
    """One ply with its images."""

    fen_before: str
    move: chess.Move
    before: np.ndarray
    after: np.ndarray


def make_world(perturbed: bool, seed: int = 0) -> World:
    """A World with the nominal or the perturbed camera."""
    cam = PERTURBED_CAMERA if perturbed else sim_model.CameraConfig()
    return World(SimConfig(camera=cam, seed=seed))


class Scene:
    """A World plus the square -> piece-name map a human's hand keeps track of."""

    def __init__(self, world: World, rng: random.Random, max_offset_m: float = 0.0):
        self.world = world
        self.rng = rng
        self.max_offset_m = max_offset_m
        self.names: dict[str, str] = {}
        self.used_reserve: set[str] = set()

    def reset(self, fen: str) -> None:
        """Set up a position (pieces centred, then nudged when offsets are on)."""
        self.names = dict(self.world.reset(fen))
        self.used_reserve = {n for n in self.names.values() if n in g.RESERVE_PIECES}
        for sq, n in self.names.items():
            self.place_off_centre(n, sq)
        mujoco.mj_forward(self.world.model, self.world.data)

    def place_off_centre(self, name: str, square: str) -> None:
        """Nudge a piece standing on `square` up to max_offset_m off its centre, and turn it
        about its axis at random (a hand, or a wrist-less arm, puts pieces down at any angle)."""
        if self.max_offset_m <= 0:
            return
        r = self.max_offset_m * math.sqrt(self.rng.random())
        a = self.rng.uniform(0, 2 * math.pi)
        x, y = self.world.geo.square_center(square)  # the cell's squares, not the paper's
        j = mujoco.mj_name2id(self.world.model, mujoco.mjtObj.mjOBJ_JOINT, name)
        adr = int(self.world.model.jnt_qposadr[j])
        self.world.data.qpos[adr : adr + 2] = (x + r * math.cos(a), y + r * math.sin(a))
        yaw = self.rng.uniform(0, 2 * math.pi)
        self.world.data.qpos[adr + 3 : adr + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))

    def put(self, name: str, square: str) -> None:
        """Teleport a piece to a square (nudged)."""
        self.world.teleport(name, square)
        self.names[square] = name
        self.place_off_centre(name, square)

    def play(self, board: chess.Board, move: chess.Move) -> None:
        """Carry out a legal move by teleports; `board` is the position before it."""
        fr, to = chess.square_name(move.from_square), chess.square_name(move.to_square)
        mover = self.names.pop(fr)
        if board.is_en_passant(move):
            cap = chess.square_name(
                chess.square(chess.square_file(move.to_square), chess.square_rank(move.from_square))
            )
            self.world.teleport(self.names.pop(cap), "off")
        elif board.is_capture(move):
            self.world.teleport(self.names.pop(to), "off")
        if move.promotion:
            self.world.teleport(mover, "off")
            color = "white" if board.turn == chess.WHITE else "black"
            kind = PIECE_TYPE_NAMES[move.promotion]
            mover = next(
                n
                for n, ck in g.RESERVE_PIECES.items()
                if ck == (color, kind) and n not in self.used_reserve
            )
            self.used_reserve.add(mover)
        self.put(mover, to)
        if board.is_castling(move):
            rank = chess.square_rank(move.from_square)
            king_side = board.is_kingside_castling(move)
            rf = chess.square_name(chess.square(7 if king_side else 0, rank))
            rt = chess.square_name(chess.square(5 if king_side else 3, rank))
            self.put(self.names.pop(rf), rt)
        mujoco.mj_forward(self.world.model, self.world.data)


def reserve_ok(board: chess.Board, move: chess.Move) -> bool:
    """False for a promotion the reserve cannot supply (start set and reserve both used up)."""
    if not move.promotion:
        return True
    color = board.turn
    have = len(board.pieces(move.promotion, color))
    start = {chess.QUEEN: 1, chess.ROOK: 2, chess.BISHOP: 2, chess.KNIGHT: 2}[move.promotion]
    return have < start + g.RESERVE_COUNTS[PIECE_TYPE_NAMES[move.promotion]]


def random_game_plies(
    world: World,
    *,
    seed: int,
    plies: int,
    max_offset_m: float = 0.0,
    rng: random.Random | None = None,
    render: Callable[[], np.ndarray] | None = None,
) -> Iterator[Ply]:
    """Seeded random legal plies (restarting when a game ends), with before/after renders;
    `rng` (instead of one seeded with `seed`) and `render` (instead of world.render, e.g. a
    camera of a cell of tests/vision_cells.py) when the caller has its own."""
    rng = rng or random.Random(seed)
    render = render or world.render
    scene = Scene(world, rng, max_offset_m)
    board = chess.Board()
    scene.reset(board.fen())
    image = render()
    for _ in range(plies):
        moves = [m for m in board.legal_moves if reserve_ok(board, m)]
        if board.is_game_over() or not moves or board.ply() > 160:
            board = chess.Board()
            scene.reset(board.fen())
            image = render()
            moves = list(board.legal_moves)
        # Prefer the interesting moves now and then so every kind shows up.
        special = [m for m in moves if board.is_capture(m) or board.is_castling(m) or m.promotion]
        move = rng.choice(special) if special and rng.random() < 0.4 else rng.choice(moves)
        fen = board.fen()
        scene.play(board, move)
        after = render()
        yield Ply(fen, move, image, after)
        board.push(move)
        image = after


PROMOTION_SQUARES: tuple[str, ...] = tuple(f + r for r in "81" for f in g.FILES)
"""Every square a pawn promotes on, corners included."""
_FILLERS = "NBRQnbrq"
"""At most one extra piece of each kind, so the reserve always has the promotion's piece."""


def _special_board(
    rng: random.Random, fixed: dict[str, str], turn: bool, fillers: int
) -> chess.Board | None:
    """`fixed` pieces (square -> symbol) plus both kings and a few random pieces away from
    them; None when the position is not legal."""
    board = chess.Board(None)
    for sq, sym in fixed.items():
        board.set_piece_at(chess.parse_square(sq), chess.Piece.from_symbol(sym))
    free = [
        s for s in chess.SQUARES if board.piece_at(s) is None and 1 <= chess.square_rank(s) <= 6
    ]
    rng.shuffle(free)
    for sym in ("K", "k"):
        if sym not in fixed.values():
            board.set_piece_at(free.pop(), chess.Piece.from_symbol(sym))
    for sym in rng.sample(_FILLERS, fillers):
        board.set_piece_at(free.pop(), chess.Piece.from_symbol(sym))
    board.turn = turn
    return board if board.is_valid() else None


Case = tuple[str, dict[str, str], bool, str, str]
"""(kind, fixed pieces by square, white to move, uci, extra: "capture", "castle" or the en
passant square)."""


def special_cases(seed: int, per_kind: int) -> list[tuple[str, str, str]]:
    """(kind, fen, uci) cases: every promotion piece on every promotion square (pushes and,
    where a piece stands diagonally in front, captures), both castlings for both colours, en
    passant for both colours; `per_kind` random surroundings each."""
    rng = random.Random(seed)
    cases = _promotion_cases()
    for white in (True, False):
        cases += _castling_cases(white) + _en_passant_cases(white)
    out: list[tuple[str, str, str]] = []
    for case in cases:
        kind = case[0]
        reps = {"castling": 3 * per_kind, "en passant": max(1, per_kind // 2)}.get(kind, per_kind)
        for _ in range(reps):
            fen = _surround(rng, case)
            if fen is not None:
                out.append((kind, fen, case[3]))
    return out


def _promotion_cases() -> list[Case]:
    """Every promotion piece on every promotion square, as a push and as each capture."""
    cases: list[Case] = []
    for to in PROMOTION_SQUARES:
        white = to[1] == "8"
        fr = to[0] + ("7" if white else "2")
        pawn = "P" if white else "p"
        for letter in "qrbn":
            cases.append((f"promotion {letter}", {fr: pawn}, white, fr + to + letter, ""))
            f = g.FILES.index(to[0])
            for df in (-1, 1):
                if 0 <= f + df < 8:
                    target = g.FILES[f + df] + to[1]
                    victim = {target: "r" if white else "R"}
                    cases.append(
                        (
                            f"promotion {letter}",
                            {fr: pawn, **victim},
                            white,
                            fr + target + letter,
                            "capture",
                        )
                    )
    return cases


def _castling_cases(white: bool) -> list[Case]:
    """Both castlings of one colour."""
    rank = "1" if white else "8"
    k, r = ("K", "R") if white else ("k", "r")
    return [
        (
            "castling",
            {"e" + rank: k, rook_file + rank: r},
            white,
            "e" + rank + to_file + rank,
            "castle",
        )
        for rook_file, to_file in (("h", "g"), ("a", "c"))
    ]


def _en_passant_cases(white: bool) -> list[Case]:
    """Every en passant capture of one colour."""
    cases: list[Case] = []
    for f in range(8):
        for df in (-1, 1):
            if 0 <= f + df < 8:
                a, b = g.FILES[f], g.FILES[f + df]
                if white:
                    cases.append(
                        (
                            "en passant",
                            {a + "5": "P", b + "5": "p"},
                            True,
                            a + "5" + b + "6",
                            b + "6",
                        )
                    )
                else:
                    cases.append(
                        (
                            "en passant",
                            {a + "4": "p", b + "4": "P"},
                            False,
                            a + "4" + b + "3",
                            b + "3",
                        )
                    )
    return cases


def _surround(rng: random.Random, case: Case) -> str | None:
    """A random position around the case's fixed pieces in which its move is legal (50
    tries), or None."""
    _kind, fixed, white, uci, extra = case
    for _try in range(50):
        board = _special_board(rng, fixed, white, rng.randint(0, 6))
        if board is None:
            continue
        if extra == "castle":
            rank = "1" if white else "8"
            board.castling_rights = chess.BB_SQUARES[
                chess.parse_square(("h" if uci[2] == "g" else "a") + rank)
            ]
        elif len(extra) == 2 and extra[1] in "36":
            board.ep_square = chess.parse_square(extra)
        if board.is_valid() and chess.Move.from_uci(uci) in board.legal_moves:
            return board.fen()
    return None
