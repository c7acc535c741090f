"""The paper's board matrix (Fig. 10-12) to FEN.

The paper's image processor hands the solver an 8x8 matrix of strings, row 0 = rank 8, column 0 =
file a; each cell is empty or names a piece by colour, type and count: `Wp1`, `Bk`, `Bn2`, or in
ARCHITECTURE.md spelling `whitepawn1`, `blackking`. Type letters follow FEN: k q r b n p.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

_SHORT = re.compile(r"^([WwBb])([KkQqRrBbNnPp])\d*$")
_LONG = re.compile(r"^(white|black)(king|queen|rook|bishop|knight|pawn)\d*$")
_LONG_LETTER = {"king": "k", "queen": "q", "rook": "r", "bishop": "b", "knight": "n", "pawn": "p"}


class MatrixError(ValueError):
    """A matrix that is not 8x8 or holds a cell that names no piece."""


def cell_to_symbol(cell: str) -> str | None:
    """FEN symbol of one cell (`Wp1` -> `P`, `Bk` -> `k`), None for an empty cell."""
    text = cell.strip()
    if not text:
        return None
    short = _SHORT.match(text)
    if short:
        letter = short.group(2).lower()
        return letter.upper() if short.group(1) in "Ww" else letter
    long = _LONG.match(text.lower())
    if long:
        letter = _LONG_LETTER[long.group(2)]
        return letter.upper() if long.group(1) == "white" else letter
    raise MatrixError(f"cell {cell!r} names no piece (want e.g. 'Wp1', 'Bk', 'whitepawn5')")


def matrix_to_placement(matrix: Sequence[Sequence[str]]) -> str:
    """The FEN placement field of a matrix."""
    if len(matrix) != 8 or any(len(row) != 8 for row in matrix):
        raise MatrixError("the board matrix must be 8 rows of 8 cells (row 0 = rank 8)")
    rows = []
    for r, row in enumerate(matrix):
        text, gap = "", 0
        for c, cell in enumerate(row):
            try:
                symbol = cell_to_symbol(cell)
            except MatrixError as exc:
                raise MatrixError(f"row {r} column {c}: {exc}") from None
            if symbol is None:
                gap += 1
                continue
            if gap:
                text, gap = text + str(gap), 0
            text += symbol
        rows.append(text + (str(gap) if gap else ""))
    return "/".join(rows)


def matrix_to_fen(matrix: Sequence[Sequence[str]], *, white_to_move: bool = True,
                  castling: str | None = None, en_passant: str = "-",
                  halfmove_clock: int = 0, fullmove_number: int = 1) -> str:
    """A full FEN. Castling rights default to those the kings and rooks on their home squares
    still allow (the matrix cannot tell whether they moved earlier)."""
    placement = matrix_to_placement(matrix)
    if castling is None:
        castling = _home_castling(matrix)
    side = "w" if white_to_move else "b"
    return f"{placement} {side} {castling} {en_passant} {halfmove_clock} {fullmove_number}"


def _home_castling(matrix: Sequence[Sequence[str]]) -> str:
    def at(row: int, col: int) -> str | None:
        return cell_to_symbol(matrix[row][col])

    rights = ""
    if at(7, 4) == "K":
        rights += ("K" if at(7, 7) == "R" else "") + ("Q" if at(7, 0) == "R" else "")
    if at(0, 4) == "k":
        rights += ("k" if at(0, 7) == "r" else "") + ("q" if at(0, 0) == "r" else "")
    return rights or "-"


PAPER_START_MATRIX: tuple[tuple[str, ...], ...] = (
    ("Br1", "Bn1", "Bb1", "Bq", "Bk", "Bb2", "Bn2", "Br2"),
    tuple(f"Bp{i}" for i in range(1, 9)),
    ("",) * 8, ("",) * 8, ("",) * 8, ("",) * 8,
    tuple(f"Wp{i}" for i in range(1, 9)),
    ("Wr1", "Wn1", "Wb1", "Wq", "Wk", "Wb2", "Wn2", "Wr2"),
)
"""The paper's Fig. 10 start position, as its image processor produced it."""
