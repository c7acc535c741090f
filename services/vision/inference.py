"""Move inference and full-board reads on top of the per-square fits (squares.py).

Only the legal moves whose from- and to-squares both changed between the images are scored (a
square "changed" when enough pixels of the window a piece on it can cover differ; every legal
move changes both squares visibly); when no legal move passes, all are scored. A move is scored
by how much better its predicted after-board explains the after image than "nothing happened"
does, summed over the squares the move changes (python-chess's piece maps before and after the
move: two squares for a normal move or capture, three for en passant, four for castling);
pieces around which nothing changed keep the before-image's fits (an unchanged piece's
off-centre offset is the one measured before). The
best move is accepted only when it also explains everything that changed: every piece it puts
down is seen, every piece it lifts is gone, and no change between the two images lies outside
the squares it touches. Otherwise the reply is a desync naming the squares where the images
changed.

A promotion is two decisions: which pawn went where (scored as above, against the moves on other
squares), and which piece now stands there. The four promotions of one pawn share most of their
evidence (the pawn gone, a piece of that colour arrived), so their scores differ only by the
type's share and that margin would always look small beside the whole move's score. The type is
decided on its own: each candidate type explains the promotion square's whole window
(squares.BoardImage.explain, walls in their shade range, neighbours' pixels discounted) with a
tight per-pixel loss cap, so that a pixel counts as matched or not and a black piece's top,
only a little lighter than its walls, outlines its shape as clearly as the silhouette does. The
confidence of a promotion is the smaller of the two margins.
"""

from __future__ import annotations

from dataclasses import dataclass

import chess
import cv2
import numpy as np

from services.common import geometry as g
from services.common.chess_moves import PIECE_TYPE_NAMES, color_name
from services.vision.squares import BoardImage

MID_HEIGHT_M = 0.035
"""Height at which a change blob is traced back to its square (about half a piece)."""


@dataclass(frozen=True)
class MoveResult:
    """What detect_move found."""

    move_uci: str | None
    """Chosen move; None on desync."""
    confidence: float
    runner_up_uci: str | None
    runner_up_confidence: float
    desync_squares: tuple[str, ...]
    reason: str
    scores: dict[str, float]
    """Score of every scored move (loss reduction, normalized gray squared x pixels)."""
    change_map: np.ndarray
    """Per-pixel absolute normalized difference after - before (canonical)."""


def _hyp(piece: chess.Piece | None) -> tuple[str, str] | None:
    if piece is None:
        return None
    return color_name(piece.color), PIECE_TYPE_NAMES[piece.piece_type]


def _gain(img: BoardImage, square: str, h: tuple[str, str] | None) -> float:
    return 0.0 if h is None else img.fit(square, *h).gain


def changed_squares(
    board: chess.Board, move: chess.Move
) -> dict[str, tuple[tuple[str, str] | None, tuple[str, str] | None]]:
    """Square -> (piece before, piece after) for every square the move changes."""
    before = board.piece_map()
    after_board = board.copy(stack=False)
    after_board.push(move)
    after = after_board.piece_map()
    out = {}
    for sq in set(before) | set(after):
        if before.get(sq) != after.get(sq):
            out[chess.square_name(sq)] = (_hyp(before.get(sq)), _hyp(after.get(sq)))
    return out


def change_blobs(
    before: BoardImage,
    after: BoardImage,
    min_area_px: int,
    threshold: float,
    ignore: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Connected regions where the two images differ (boolean masks), larger than min_area_px."""
    diff = np.abs(after.normalized - before.normalized) > threshold
    if ignore is not None:
        diff &= ~ignore
    diff = cv2.morphologyEx(diff.astype(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(diff, connectivity=8)
    return [labels == i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area_px]


def blob_squares(img: BoardImage, blob: np.ndarray) -> list[str]:
    """Squares holding at least a quarter of a change blob, traced back to the board at half a
    piece's height (a tall piece's top leans away from the camera's nadir)."""
    cal = img.model.cal
    vs, us = np.nonzero(blob)
    x, y = cal.canonical_to_board(us.astype(np.float64), vs.astype(np.float64))
    cx, cy, cz = cal.camera_m
    k = (cz - MID_HEIGHT_M) / cz
    x, y = cx + (x - cx) * k, cy + (y - cy) * k
    f = np.floor(x / cal.grid.square_m + 4.0).astype(np.int64)
    r = np.floor(y / cal.grid.square_m + 4.0).astype(np.int64)
    on = (f >= 0) & (f < 8) & (r >= 0) & (r < 8)
    counts = np.bincount((r[on] * 8 + f[on]), minlength=64)
    total = max(len(x), 1)
    return sorted(g.FILES[i % 8] + g.RANKS[i // 8] for i in np.nonzero(counts >= 0.25 * total)[0])


def changed_pixels(before: BoardImage, change: np.ndarray) -> np.ndarray:
    """Where the two images differ by more than the config's threshold (specks opened away)."""
    config = before.model.config
    out: np.ndarray = cv2.morphologyEx(
        (change > config.change_threshold).astype(np.uint8),
        cv2.MORPH_OPEN,
        np.ones((2, 2), np.uint8),
    )
    return out


def touched_squares(before: BoardImage, diff: np.ndarray) -> set[str]:
    """Squares whose reach (the window a piece standing on them can cover) holds at least half
    a minimum change area of changed pixels (`diff`, from changed_pixels)."""
    config = before.model.config
    integral = cv2.integral(diff)
    need = 0.5 * config.min_change_area_frac * config.px_per_square**2
    out = set()
    for sq, (v0, v1, u0, u1) in before.model.reach.items():
        count = integral[v1, u1] - integral[v0, u1] - integral[v1, u0] + integral[v0, u0]
        if count >= need:
            out.add(sq)
    return out


def promotion_types(
    after: BoardImage, board_after: chess.Board, square: str
) -> list[tuple[str, float]]:
    """The promotion types ranked by how well each explains `square` in the after image, with
    the pixels of the pieces around it (as the move leaves them) discounted."""
    config = after.model.config
    color = "white" if board_after.color_at(chess.parse_square(square)) else "black"
    sq = chess.parse_square(square)
    total = np.zeros(after.normalized.shape, np.float32)
    for other, piece in board_after.piece_map().items():
        if other != sq and chess.square_distance(other, sq) == 1:
            h = _hyp(piece)
            assert h is not None
            name = chess.square_name(other)
            total += after.coverage(name, h[1], after.fit(name, *h))
    free = 1.0 - np.clip(total, 0.0, 1.0)
    scores = {
        PIECE_TYPE_NAMES[p]: after.explain(
            square, color, PIECE_TYPE_NAMES[p], weight=free, cap=config.type_loss_cap
        )
        for p in (chess.QUEEN, chess.ROOK, chess.BISHOP, chess.KNIGHT)
    }
    return sorted(scores.items(), key=lambda kv: kv[1], reverse=True)


def detect_move(fen_before: str, before: BoardImage, after: BoardImage) -> MoveResult:
    """Choose the legal move that best explains before -> after, or report a desync."""
    config = before.model.config
    board = chess.Board(fen_before)
    change = np.abs(after.normalized - before.normalized)
    diff = changed_pixels(before, change)
    touched = touched_squares(before, diff)
    after.adopt_fits(before, diff.astype(bool))
    scores, anatomy = _scored_moves(board, touched, after)
    min_area = int(config.min_change_area_frac * config.px_per_square**2)

    def changed() -> list[str]:
        """Squares where the images changed (only a desync names them)."""
        blobs = change_blobs(before, after, min_area, config.change_threshold)
        return sorted({s for blob in blobs for s in blob_squares(after, blob)})

    def desync(reason: str, best: str | None = None) -> MoveResult:
        return MoveResult(None, 0.0, best, 0.0, tuple(changed()), reason, scores, change)

    if not scores:
        return desync("no legal move in the position")
    ranked = sorted(scores, key=lambda u: scores[u], reverse=True)
    best = ranked[0]
    s1 = scores[best]
    # The runner-up moves other pieces or to other squares (a promotion's siblings are the
    # type decision's, below).
    others = [u for u in ranked[1:] if u[:4] != best[:4]]
    s2 = scores[others[0]] if others else 0.0
    runner = others[0] if others else None
    if s1 <= 0:
        return desync(
            "nothing changed that a legal move explains"
            if changed()
            else "no change between the images",
            best,
        )
    type_margin: tuple[float, str] | None = None
    if len(best) == 5:
        best, type_margin = _promotion_choice(board, best, after)
    # Does the best move explain everything?
    bad, explained = _misfits(anatomy[best], before, after)
    left = change_blobs(before, after, min_area, config.change_threshold, ignore=explained)
    extra = sorted({s for blob in left for s in blob_squares(after, blob)})
    if bad or extra:
        return desync(_misfit_reason(best, bad, extra), best)
    conf = float(np.clip((s1 - max(s2, 0.0)) / s1, 0.0, 1.0))
    if type_margin is not None and type_margin[0] < conf:
        conf, runner = type_margin
    return MoveResult(best, conf, runner, 1.0 - conf, (), "", scores, change)


Anatomy = dict[str, tuple[tuple[str, str] | None, tuple[str, str] | None]]
"""Square -> (what stands there before, after) for the squares a move changes."""


def _scored_moves(
    board: chess.Board, touched: set[str], after: BoardImage
) -> tuple[dict[str, float], dict[str, Anatomy]]:
    """Each candidate move's score (what the after image gains by it) and the squares it
    changes; the candidates are the legal moves whose squares both changed, or all of them."""
    legal = list(board.legal_moves)
    candidates = [
        m
        for m in legal
        if chess.square_name(m.from_square) in touched and chess.square_name(m.to_square) in touched
    ] or legal
    scores: dict[str, float] = {}
    anatomy: dict[str, Anatomy] = {}
    for move in candidates:
        ch = changed_squares(board, move)
        anatomy[move.uci()] = ch
        scores[move.uci()] = sum(
            _gain(after, s, a) - _gain(after, s, b) for s, (b, a) in ch.items()
        )
    return scores, anatomy


def _misfit_reason(best: str, bad: list[str], extra: list[str]) -> str:
    """A desync's reason: the squares the best move does not fit, the changes it leaves."""
    what = []
    if bad:
        what.append(f"{best} does not fit {', '.join(sorted(set(bad)))}")
    if extra:
        what.append(f"changes at {', '.join(extra)} that {best} does not explain")
    return "; ".join(what)


def _promotion_choice(
    board: chess.Board, uci: str, after: BoardImage
) -> tuple[str, tuple[float, str]]:
    """A promotion's piece type as the after image shows it, and the type's (confidence,
    runner-up move)."""
    board_after = board.copy(stack=False)
    board_after.push_uci(uci)
    kinds = promotion_types(after, board_after, uci[2:4])
    letter: dict[str, str] = {PIECE_TYPE_NAMES[p]: chess.piece_symbol(p) for p in PIECE_TYPE_NAMES}
    best = uci[:4] + letter[kinds[0][0]]
    runner = uci[:4] + letter[kinds[1][0]]
    e1, e2 = kinds[0][1], kinds[1][1]
    if e1 > 0:
        return best, (float(np.clip((e1 - max(e2, 0.0)) / e1, 0.0, 1.0)), runner)
    return best, (0.0, runner)


def _misfits(
    anatomy: Anatomy, before: BoardImage, after: BoardImage
) -> tuple[list[str], np.ndarray]:
    """The squares a move changes whose after image does not show what it leaves there, and
    the pixels its pieces cover before and after (the change it explains)."""
    config = before.model.config
    bad: list[str] = []
    explained = np.zeros(after.normalized.shape, bool)
    for s, (b, a) in anatomy.items():
        if a is not None:
            loc = after.fit(s, *a)
            if loc.ratio < config.present_frac:
                bad.append(s)
            explained |= after.silhouette_mask(s, a[1], loc.shift_px, angle_rad=loc.angle_rad)
        if b is not None:
            loc_b = before.fit(s, *b)
            explained |= before.silhouette_mask(s, b[1], loc_b.shift_px, angle_rad=loc_b.angle_rad)
            if a is None and after.fit(s, *b).ratio >= config.present_frac:
                bad.append(s)
    return bad, explained


def read_placement(img: BoardImage) -> dict[str, tuple[str, str]]:
    """Square -> (colour, type) for every square where a piece explains the image.

    First pass, per square the screen lets through (squares.BoardImage.candidate_colors): is a
    piece there and which colour (the best gain over the empty board,
    squares.BoardImage.read_square)."""
    out: dict[str, tuple[str, str]] = {}
    for sq, colors in img.candidate_colors().items():
        h, _ = img.read_square(sq, colors)
        if h is not None:
            out[sq] = h
    # Second pass, the type: a hypothesis on one square must not get credit for a neighbour's
    # pixels (a tall piece's top leans into the next square, and a bigger footprint shifted
    # toward it would claim that dark or bright blob as its own). Each square's candidates of the
    # seen colour are compared by how well they explain the window (squares.BoardImage.explain)
    # with the other pieces' fitted silhouettes discounted.
    fits = {sq: img.fit(sq, *h) for sq, h in out.items()}
    cover = {sq: img.coverage(sq, h[1], fits[sq]) for sq, h in out.items()}
    total = sum(cover.values(), np.zeros(img.normalized.shape, np.float32))
    for sq, (color, _) in out.items():
        free = 1.0 - np.clip(total - cover[sq], 0.0, 1.0)
        scores = {
            kind: img.explain(sq, color, kind, weight=free, near=fits[sq].shift_px)
            for kind in g.PIECE_TYPES
        }
        out[sq] = (color, max(scores, key=lambda kind: scores[kind]))
    return out


def mismatched_squares(placement_field: str, expected_fen: str) -> tuple[str, ...]:
    """Squares whose piece differs between a read placement and an expected FEN."""
    a = chess.Board(None)
    a.set_board_fen(placement_field)
    b = chess.Board(None)
    b.set_board_fen(expected_fen.split(" ")[0])
    return tuple(chess.square_name(s) for s in chess.SQUARES if a.piece_at(s) != b.piece_at(s))


def piece_offset_m(img: BoardImage, square: str, hyp: tuple[str, str]) -> tuple[float, float]:
    """(dx, dy) of a piece's base centre from its square's centre, from its best fit.

    The fit shifts the whole projected template (top, sides) in the canonical (board-plane)
    image; the top, which dominates the fit, moves by cz / (cz - h) times the base's shift, so
    the shift is scaled back by the camera height over the piece's mid height."""
    loc = img.fit(square, *hyp)
    cal = img.model.cal
    h = img.model.config.look.heights_m[hyp[1]]
    cz = cal.camera_m[2]
    k = (cz - 0.75 * h) / cz
    du, dv = loc.shift_px
    return (du * cal.m_per_px * k, -dv * cal.m_per_px * k)


def off_centre(
    img: BoardImage, placement: dict[str, tuple[str, str]]
) -> dict[str, tuple[float, float]]:
    """Square -> (dx, dy) for the pieces of `placement` farther than the config's report
    threshold from their square's centre."""
    limit = img.model.config.report_off_centre_m
    out: dict[str, tuple[float, float]] = {}
    for sq, hyp in placement.items():
        dx, dy = piece_offset_m(img, sq, hyp)
        if float(np.hypot(dx, dy)) > limit:
            out[sq] = (dx, dy)
    return out
