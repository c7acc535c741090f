"""Vision that learns the board it is shown: find the board, learn its look, read moves.

Told only the camera's intrinsics and the square size (schemas.messages.CameraIntrinsics).

- `learn(image, fen)`: the board and the camera pose from the chequer's corners
  (board_pose), which placement of them is right (the turn, a1, the hidden rows) from the known
  position (the light and dark empty squares must sort into two tight groups, white's pieces
  lighter than black's), then the look (look.learn); the image is then read back and must show
  the position it was said to show.
- `detect_move(fen_before, before, after)`: the pose is followed on the after image (a knocked
  camera: the before image is warped onto the new pose). Pixels that changed (after the global
  light change is divided out) are summed per square column; every legal move is scored by how
  well the squares it changes are the squares that changed; the best is confirmed only when
  the squares it empties look empty, the squares it fills show the mover's colour and no
  change lies outside the columns of the squares it touches (an arm, a hand, a knocked
  neighbour, a piece gone elsewhere: a desync naming the squares, never a move). A promotion's
  piece is the type whose learned shape is closest (look.shape_of).
- `read_board(image)`: every square, nearest the camera first (so a nearer piece's column is
  known when a farther square is read), empty or a colour, and the type by shape.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import chess
import cv2
import numpy as np

from schemas.messages import CameraIntrinsics
from services.vision import board_pose, board_read, sampling
from services.vision import look as lk
from services.vision.board_pose import BoardNotFound, BoardPose
from services.vision.sampling import SquareMaps


class PositionMismatch(Exception):
    """The first image does not show the position it was said to show."""

    def __init__(self, squares: list[str], seen: str):
        self.squares = squares
        self.seen = seen
        super().__init__(f"the image does not show the given position at "
                         f"{', '.join(squares)} (seen {seen})")


CHANGE_FRAC = 0.08
"""Share of a square's column that must change for the square to count as changed."""
EXTRA_FRAC = 0.03
"""A change blob outside a move's columns larger than this share of a square's projected area
is a desync."""
SHADOW_CHROMA = 0.012
"""Chromaticity distance (r, g, b over their sum) within which an RGB pixel has a square's
hue."""
AMBIGUOUS_CONF = 0.35
"""Below this confidence the best move and the runner-up are both judged by the look of every
square either changes: the one that fits is taken, neither or both is a refusal."""
REFINE_TYPE_CONF = 0.5
"""A promoted piece's shape is kept as its type's only when the type was this clear (a wrong
one kept would draw the next promotions to it)."""
APPEARANCE_WEIGHT = 0.3
"""Score of one square that looks (or does not look) as a move leaves it, in changed-share
units."""
CHECK_SEEN = 0.8
"""The first image is checked against its position on the squares seen at least this whole."""
SEEN_FRAC = 0.4
"""A square is read only where nearer pieces leave at least this share of its samples seen."""
PIECE_FRAC = 0.08
"""Share of a square's seen samples (base and axis) that show a piece's colour from which the
square counts as occupied (the smallest piece, shifted 8 mm, covers more)."""


@dataclass(frozen=True)
class MoveResult:
    """What detect_move found (the fields DetectMoveReply carries)."""

    move_uci: str | None
    confidence: float
    runner_up_uci: str | None
    runner_up_confidence: float
    desync_squares: tuple[str, ...]
    reason: str
    scores: dict[str, float]
    margin: float = 0.0
    """Best score less the runner-up's (changed-share units; for a promotion the type's
    shape distance gap when smaller)."""


def _names(squares: list[int] | set[int]) -> list[str]:
    return sorted(chess.square_name(s) for s in squares)


def _placement_fen(placement: dict[int, chess.Piece]) -> str:
    b = chess.Board(None)
    for s, p in placement.items():
        b.set_piece_at(s, p)
    return b.board_fen()


class LearnedVision:
    """One cell's vision: pose, look and the last image."""

    def __init__(self, intrinsics: CameraIntrinsics):
        self.intrinsics = intrinsics
        self.k = board_pose.camera_matrix(intrinsics)
        self.square_m = intrinsics.square_m
        self.pose: BoardPose | None = None
        self.maps: SquareMaps | None = None
        self.look: lk.Look | None = None
        self.retracks = 0
        self._empty: list[int] = []
        """The squares last known empty (where a frame's light is measured, look.set_gain)."""
        self.last_extra: list[np.ndarray] = []
        """The change blobs the last detection found unexplained (for debugging views)."""
        self._bank: board_read.PatchBank | None = None
        """The learned patches as read_board compares them (rebuilt as the look learns)."""
        self._first_patches: board_read.Patches = {}
        """The patches learned from the known position (the bank keeps them all game)."""
        self._tops: board_read.TopBank | None = None
        """The black pieces' cross-sections learned from the known position (read_board's
        types of black pieces: their walls, black too, lengthen their patches)."""

    # --- learning ---------------------------------------------------------------------------

    def _check_size(self, image: np.ndarray) -> None:
        if image.shape[:2] != (self.intrinsics.height_px, self.intrinsics.width_px):
            raise BoardNotFound(f"image is {image.shape[1]}x{image.shape[0]} px, the camera's "
                                f"intrinsics say {self.intrinsics.width_px}x"
                                f"{self.intrinsics.height_px}")

    def learn(self, image: np.ndarray, fen: str) -> None:
        """Find the board and learn its look from an image of `fen`'s position; BoardNotFound,
        look.CannotLearn or PositionMismatch (naming the squares) otherwise."""
        board = chess.Board(fen)
        self.find_pose(image, board)
        assert self.maps is not None
        self.look = lk.learn(image, self.maps, board)
        self._first_patches = {k: list(v) for k, v in self.look.patches.items()}
        self._tops = board_read.TopBank.learn(self.look, self.maps, lk.channels(image), board,
                                              chess.BLACK)
        wrong, seen = self.check(image, board)
        if wrong:
            self.look = None
            raise PositionMismatch(_names(wrong), _placement_fen(seen))

    def check(self, image: np.ndarray, board: chess.Board
              ) -> tuple[list[int], dict[int, chess.Piece]]:
        """The squares where this image contradicts `board`'s position (empty or occupied,
        the piece's colour), and what was read. Only squares seen nearly whole are checked: a
        piece half hidden behind a nearer one may show only walls as pale as the square
        behind it."""
        self._empty = [s for s in chess.SQUARES if board.piece_at(s) is None]
        seen = self.read_board(image)
        want = board.piece_map()
        wrong = [s for s in chess.SQUARES
                 if self._seen_share(s, set(want)) >= CHECK_SEEN
                 and ((seen.get(s) is None) != (want.get(s) is None)
                      or (s in seen and s in want and seen[s].color != want[s].color))]
        return wrong, seen

    def find_pose(self, image: np.ndarray, board: chess.Board) -> BoardPose:
        """The board and the camera pose in an image of `board`'s position (the placement of
        the found corners that fits the position best); BoardNotFound otherwise."""
        self._check_size(image)
        gray = board_pose.to_gray(image)
        grid = board_pose.find_grid(gray)
        best: tuple[float, BoardPose, SquareMaps] | None = None
        for pose in board_pose.candidates(grid, self.k, self.square_m):
            maps = SquareMaps.build(pose, gray.shape)
            if not maps.inside():
                continue
            score = _placement_score(gray, maps, board)
            if best is None or score > best[0]:
                best = (score, pose, maps)
        if best is None:
            raise BoardNotFound("no chequer board found: the corners found do not place a "
                                "whole 8x8 board inside the image")
        self.pose, self.maps = best[1], best[2]
        return best[1]

    # --- per frame ---------------------------------------------------------------------------

    def _follow(self, gray: np.ndarray) -> bool:
        """Refine the pose on a new frame from the inner corners; True when it moved."""
        assert self.pose is not None
        s = self.square_m
        lines = np.array([(i, j) for i in range(1, 8) for j in range(1, 8)], np.float64)
        obj = np.concatenate([(lines - 4) * s, np.zeros((len(lines), 1))], axis=1)
        pred = self.pose.project(obj).astype(np.float32)
        win = 3 if min(gray.shape) <= 300 else 4
        ref = cv2.cornerSubPix(gray, pred.reshape(-1, 1, 2).copy(), (win, win), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.05)
                               ).reshape(-1, 2)
        moved = ref - pred
        med = np.median(moved, axis=0)
        if float(np.hypot(*med)) < 0.35:
            return False
        ok = np.linalg.norm(moved - med, axis=1) < 1.0
        if ok.sum() < 12:
            return False
        pose = board_pose.solve(ref[ok].astype(np.float64), self.k, s, lines[ok])
        if pose is None:
            return False
        self.pose = pose
        self.maps = SquareMaps.build(pose, gray.shape)
        self.retracks += 1
        return True

    def _ground_h(self, pose: BoardPose) -> np.ndarray:
        s = self.square_m
        pts = np.array([[-4 * s, -4 * s], [4 * s, -4 * s], [4 * s, 4 * s], [-4 * s, 4 * s]])
        img = pose.project(np.concatenate([pts, np.zeros((4, 1))], axis=1))
        return cv2.getPerspectiveTransform(pts.astype(np.float32), img.astype(np.float32))

    def _ready(self) -> tuple[BoardPose, SquareMaps, lk.Look]:
        if self.pose is None or self.maps is None or self.look is None:
            raise BoardNotFound("vision has not learned the board yet: send the first image "
                                "of a known position")
        return self.pose, self.maps, self.look

    def detect_move(self, fen_before: str, before: np.ndarray, after: np.ndarray
                    ) -> MoveResult:
        """The legal move between two images, or a desync."""
        self._check_size(after)
        pose0, _, look = self._ready()
        gray_after = _gray_u8(after)
        b_img, a_img = lk.channels(before), lk.channels(after)
        if self._follow(gray_after):
            h = self._ground_h(self.pose) @ np.linalg.inv(self._ground_h(pose0))  # type: ignore[arg-type]
            b_img = lk.channels(cv2.warpPerspective(before, h, before.shape[1::-1],
                                                    borderMode=cv2.BORDER_REPLICATE))
        maps = self.maps
        assert maps is not None
        board = chess.Board(fen_before)
        self._empty = [s for s in chess.SQUARES if board.piece_at(s) is None]
        lk.set_gain(look, maps, a_img, self._empty)
        changed = self._changed(b_img, a_img, maps)
        foot = maps.column_sum(changed, "foot") / np.maximum(maps.column_area("foot"), 1.0)
        col = maps.column_sum(changed, "own") / np.maximum(maps.column_area("own"), 1.0)
        # A square's foot tells whether it changed, unless nearer pieces (standing before and
        # after) hide nearly all of it: then its own part of the column does.
        occupied_before = set(board.piece_map())
        frac = foot.copy()
        for s in chess.SQUARES:
            if col[s] >= CHANGE_FRAC and foot[s] < CHANGE_FRAC:
                hidden = lk.occluded(maps, occupied_before - {s}, s, maps.base_px[s])
                if hidden.mean() > 0.85:
                    frac[s] = col[s]
        touched = {s for s in chess.SQUARES if frac[s] >= CHANGE_FRAC}
        scores: dict[str, float] = {}
        anatomy: dict[str, dict[int, tuple[chess.Piece | None, chess.Piece | None]]] = {}
        for move in board.legal_moves:
            ch = _changed_squares(board, move)
            anatomy[move.uci()] = ch
            # What the move changes, less what changed that it does not explain (the squares
            # behind the ones it changes may change with them: a piece hides their feet).
            explained = set(ch).union(*(maps.hides[s] for s in ch))
            scores[move.uci()] = float(sum(frac[s] - CHANGE_FRAC for s in ch)
                                       - sum(frac[s] for s in touched - explained))
        # The moves that explain the changes best are told apart by the look of the squares
        # they change (a square whose foot a nearer piece hides changes with its neighbour).
        top = sorted(scores, key=lambda u: scores[u], reverse=True)[:6]
        for u in top:
            if scores[u] > 0:
                scores[u] += APPEARANCE_WEIGHT * self._fits(a_img, board, anatomy[u])
        if not scores:
            return MoveResult(None, 0.0, None, 0.0, tuple(_names(touched)),
                              "no legal move in the position", scores)
        ranked = sorted(scores, key=lambda u: scores[u], reverse=True)
        best = ranked[0]
        others = [u for u in ranked[1:] if u[:4] != best[:4]]
        runner = others[0] if others else None
        s1, s2 = scores[best], (scores[runner] if runner else 0.0)
        if not touched:
            return MoveResult(None, 0.0, None, 0.0, (), "nothing changed", scores)
        ch = anatomy[best]
        missing = [s for s in ch if frac[s] < CHANGE_FRAC]
        if missing:
            return MoveResult(None, 0.0, best, 0.0, tuple(_names(touched | set(missing))),
                              f"no legal move explains the changes at "
                              f"{', '.join(_names(touched))}", scores)
        bad = self._misfits(a_img, board, best, ch)
        extra = self._extra_changes(changed, maps, list(ch), b_img, a_img)
        if bad or extra:
            what = []
            if bad:
                what.append(f"{best} does not fit {', '.join(_names(bad))}")
            if extra:
                what.append(f"changes at {', '.join(_names(extra))} that {best} does not "
                            "explain")
            return MoveResult(None, 0.0, best, 0.0, tuple(_names(set(bad) | extra)),
                              "; ".join(what), scores)
        conf = float(np.clip((s1 - max(s2, 0.0)) / max(s1, 1e-9), 0.0, 1.0))
        margin = s1 - s2
        if runner is not None and conf < AMBIGUOUS_CONF and s2 > 0:
            # Close: each is judged on the squares either changes, as it would leave them
            # (the one that moved a piece that still stands there does not fit).
            both = set(ch) | set(anatomy[runner])
            if not self._misfits(a_img, board, runner, both):
                if self._misfits(a_img, board, best, both):
                    best, runner, ch = runner, best, anatomy[runner]
                    s1, s2 = s2, s1
                    conf = float(np.clip((s1 - max(s2, 0.0)) / max(abs(s1), 1e-9), 0.0, 1.0))
                    margin = s1 - s2
                else:
                    # nearer pieces hide what would tell them apart: ask again, never guess
                    return MoveResult(None, conf, runner, 0.0, tuple(_names(both)),
                                      f"{best} or {runner}: the images do not tell them "
                                      f"apart (confidence {conf:.2f})", scores, margin)
        move = chess.Move.from_uci(best)
        if move.promotion:
            patch = lk.patch_of(look, maps, a_img, move.to_square, board.turn)
            types = lk.patch_type(look, patch, board.turn, (chess.QUEEN, chess.ROOK,
                                                            chess.BISHOP, chess.KNIGHT))
            t, d1 = types[0]
            d2 = types[1][1] if len(types) > 1 else 1.0
            best = best[:4] + chess.piece_symbol(t)
            type_conf = float(np.clip((d2 - d1) / max(d2, 1e-9), 0.0, 1.0))
            if type_conf < conf:
                conf, margin = type_conf, d2 - d1
                runner = best[:4] + chess.piece_symbol(types[1][0]) if len(types) > 1 else None
        if not move.promotion or conf >= REFINE_TYPE_CONF:
            # legality names the type of every moved piece but a promoted one
            after_board = board.copy(stack=False)
            after_board.push(chess.Move.from_uci(best))
            self._refine(a_img, after_board, chess.Move.from_uci(best),
                         [s for s, (_, a) in ch.items() if a is None])
            self._empty = [s for s in chess.SQUARES if after_board.piece_at(s) is None]
        return MoveResult(best, conf, runner, 1.0 - conf, (), "", scores, margin)

    def _changed(self, b_img: np.ndarray, a_img: np.ndarray, maps: SquareMaps) -> np.ndarray:
        """Pixels that changed between the images beyond noise and a global light change
        (computed where a square's reach is: nothing beside the board is a move)."""
        assert self.look is not None
        r0, r1, c0, c1 = maps.box
        b = b_img[r0:r1, c0:c1].astype(np.float32)
        a = a_img[r0:r1, c0:c1].astype(np.float32)
        flat_a, flat_b = a.reshape(-1, a.shape[2]), b.reshape(-1, b.shape[2])
        step = max(1, len(flat_a) // 20000)
        # the light's change: the median ratio (most pixels did not change; a median of the
        # values themselves would jump between the light and dark squares' levels)
        gain = np.median((flat_a[::step] + 1.0) / (flat_b[::step] + 1.0), axis=0)
        g = gain.astype(np.float32).reshape(1, 1, -1)
        d = np.abs(a - np.minimum(b * g, 255.0))
        # A saturated pixel does not follow the light: allow it the light's whole change.
        sat = (a >= 250.0) | (b >= 250.0)
        d = np.where(sat, np.maximum(d - 255.0 * np.abs(1.0 - g), 0.0), d)
        diff = d[..., 0] if d.shape[2] == 1 else np.maximum(np.maximum(d[..., 0], d[..., 1]),
                                                            d[..., 2])
        thr = max(0.25 * min(self.look.contrast, self.look.least_gap), 4.0 * self.look.noise,
                  4.0)
        out = np.zeros(maps.shape, np.uint8)
        out[r0:r1, c0:c1] = cv2.morphologyEx((diff > thr).astype(np.uint8), cv2.MORPH_OPEN,
                                             np.ones((2, 2), np.uint8))
        return out

    def _misfits(self, img: np.ndarray, board: chess.Board, uci: str, squares: Iterable[int]
                 ) -> list[int]:
        """Of these squares, those that do not look as the move leaves them."""
        after_board = board.copy(stack=False)
        after_board.push(chess.Move.from_uci(uci))
        occupied = set(after_board.piece_map())
        bad = []
        for s in squares:
            a = after_board.piece_at(s)
            if a is None and not self._looks_empty(img, s, occupied):
                bad.append(s)
            if a is not None and not self._shows_color(img, s, a.color, occupied):
                bad.append(s)
        return bad

    def _fits(self, img: np.ndarray, board: chess.Board,
              ch: dict[int, tuple[chess.Piece | None, chess.Piece | None]]) -> float:
        """+1 for each square a move changes that looks as the move leaves it, -1 for each
        that does not (0 where nearer pieces hide it)."""
        occupied = set(board.piece_map())
        for s, (_, a) in ch.items():
            if a is None:
                occupied.discard(s)
            else:
                occupied.add(s)
        total = 0.0
        for s, (_, a) in ch.items():
            if a is None:
                votes = self._votes(img, s, occupied, low=True)
                if votes is not None:
                    total += 1.0 if _foreign(votes, s) < PIECE_FRAC else -1.0
            else:
                votes = self._votes(img, s, occupied)
                if votes is not None:
                    total += 1.0 if self._shows_color(img, s, a.color, occupied) else -1.0
        return total

    def _seen_share(self, square: int, occupied: set[int]) -> float:
        """Share of a square's samples that no nearer piece hides."""
        assert self.maps is not None
        pts = np.concatenate([self.maps.base_px[square], self.maps.axis_px[square]])
        return 1.0 - float(lk.occluded(self.maps, occupied, square, pts).mean())

    def _votes(self, img: np.ndarray, square: int, occupied: set[int], low: bool = False
               ) -> np.ndarray | None:
        """Classes (look.CLASSES) of the square's base and axis samples that no nearer
        piece hides; None when too few are seen to tell (a piece's walls may look like the
        square behind it). `low`: to tell that it is empty: only the axis samples whose line
        of sight ends on the square itself when it is empty (higher ones then show what
        stands behind), and hidden wherever a nearer piece's column may reach."""
        assert self.maps is not None and self.look is not None
        axis = self.maps.axis_px[square][:2] if low else self.maps.axis_px[square]
        pts = np.concatenate([self.maps.base_px[square], axis])
        hidden = lk.occluded(self.maps, occupied, square, pts, tall=low)
        if hidden.mean() > 1.0 - SEEN_FRAC:
            return None
        cls = self.look.classify(np.full(len(pts), square), sampling.sample(img, pts))
        out: np.ndarray = cls[~hidden]
        return out

    def _axis_color(self, img: np.ndarray, square: int, occupied: set[int]) -> bool | None:
        """The colour most of the square's axis samples that no nearer piece hides show (the
        piece's own body: a shadow it casts on its square falls on the base samples), a
        sample paler than both the light squares and the learned white counted white (a lit
        boxwood top may be paler than the learned white, a median over shaded bodies); None
        when none shows either."""
        assert self.maps is not None and self.look is not None
        pts = self.maps.axis_px[square]
        seen = ~lk.occluded(self.maps, occupied, square, pts)
        vals = sampling.sample(img, pts)[seen]
        cls = self.look.classify(np.full(len(vals), square), vals)
        n = vals / np.maximum(self.look.level[square] * self.look.gain, 1.0)
        cents = self.look.centroids
        pale = np.linalg.norm(n, axis=1) > PALE * max(float(np.linalg.norm(cents["light"])),
                                                       float(np.linalg.norm(cents["white"])))
        white = int(np.sum((cls == 2) | ((cls == 4) & pale)))
        black = int(np.sum(cls == 3))
        return None if white == black == 0 else white >= black

    def _looks_empty(self, img: np.ndarray, square: int, occupied: set[int]) -> bool:
        """Hardly any sample where a piece would stand shows other than the square's own
        colour (a piece's walls may be shaded like the other squares)."""
        votes = self._votes(img, square, occupied, low=True)
        return votes is None or _foreign(votes, square) < PIECE_FRAC

    def _shows_color(self, img: np.ndarray, square: int, color: bool, occupied: set[int]
                     ) -> bool:
        """Enough samples show a piece, and no fewer of them the mover's colour than the
        other (a white piece's walls may show neither)."""
        votes = self._votes(img, square, occupied)
        if votes is None:
            return True
        own, other = np.sum(votes == (2 if color else 3)), np.sum(votes == (3 if color else 2))
        return bool(_foreign(votes, square) >= PIECE_FRAC and own >= other)

    def _extra_changes(self, changed: np.ndarray, maps: SquareMaps, squares: list[int],
                       b_img: np.ndarray, a_img: np.ndarray) -> set[int]:
        """Squares under change blobs that the reaches of `squares` do not cover (in colour,
        a change that shows a square's hue before and after is a shadow moving, left out)."""
        left = changed.copy()
        left[~maps.board_mask] = 0  # trays and the table: captured pieces go there
        left[maps.reach_mask(squares)] = 0
        if a_img.shape[2] == 3 and left.any():
            left[self._board_hued(b_img, left) & self._board_hued(a_img, left)] = 0
        n, labels, stats, _ = cv2.connectedComponentsWithStats(left, connectivity=8)
        area = float(np.median(maps.column_area())) / (1 + sampling.COLUMN_SQUARES)
        out: set[int] = set()
        self.last_extra = []
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < EXTRA_FRAC * area:
                continue
            blob = labels == i
            counts = maps.column_sum(blob.astype(np.uint8))
            out.add(int(np.argmax(counts)))
            self.last_extra.append(blob)
        return out

    def _board_hued(self, img: np.ndarray, where: np.ndarray) -> np.ndarray:
        """Which of the `where` pixels of an RGB frame have the hue of a light or a dark
        square (the light's colour is the board's across it: the median square's)."""
        assert self.look is not None
        out = np.zeros(where.shape, bool)
        vs, us = np.nonzero(where)
        px = img[vs, us].astype(np.float64) + 1.0
        chroma = px / px.sum(axis=1, keepdims=True)
        light = np.median(self.look.level, axis=0)
        refs = np.stack([light, light * self.look.centroids["dark"]]) + 1.0
        refs = refs / refs.sum(axis=1, keepdims=True)
        d = np.linalg.norm(chroma[:, None, :] - refs[None, :, :], axis=2).min(axis=1)
        out[vs[d < SHADOW_CHROMA], us[d < SHADOW_CHROMA]] = True
        return out

    def _refine(self, img: np.ndarray, board_after: chess.Board, move: chess.Move,
                emptied: list[int]) -> None:
        """Keep what this image shows of the moved piece's shape, and measure the light on
        the squares the move emptied."""
        assert self.maps is not None and self.look is not None
        occupied = set(board_after.piece_map())
        for s in emptied:
            lk.relevel(self.look, self.maps, img, s, occupied)
        piece = board_after.piece_at(move.to_square)
        if piece is not None:
            lk.add_shape(self.look, (piece.color, piece.piece_type),
                         lk.shape_of(self.look, self.maps, img, move.to_square, piece.color))
            lk.add_patch(self.look, (piece.color, piece.piece_type),
                         lk.patch_of(self.look, self.maps, img, move.to_square, piece.color))

    # --- full-board read ---------------------------------------------------------------------

    def read_board(self, image: np.ndarray) -> dict[int, chess.Piece]:
        """Square -> piece seen in one image (pose followed first): occupancy and colour
        square by square, nearest the camera first, then the types together
        (board_read.plausible)."""
        self._check_size(image)
        _, _, look = self._ready()
        self._follow(_gray_u8(image))
        maps = self.maps
        assert maps is not None
        img = lk.channels(image)
        look.gain = board_read.frame_gain(look, maps, img)
        colors: dict[int, bool] = {}
        for s in sorted(chess.SQUARES, key=lambda q: maps.depth_m[q]):
            occ = set(colors)
            # Empty or not from what no nearer piece's column may reach (a tall piece in
            # front leans over it); where that is too little, from what their bodies leave
            # seen; hidden for the most part: what is seen of it is all there is.
            low = self._votes(img, s, occ, low=True)
            votes = self._votes(img, s, occ)
            if votes is None:
                votes = self._votes(img, s, set())
            assert votes is not None
            if _foreign(low if low is not None else votes, s) < PIECE_FRAC:
                continue
            color = self._axis_color(img, s, occ)
            colors[s] = bool(np.sum(votes == 2) >= np.sum(votes == 3)) if color is None \
                else color
        return board_read.plausible(self._type_costs(img, colors))

    def _type_costs(self, img: np.ndarray, colors: dict[int, bool]
                    ) -> dict[int, tuple[bool, dict[int, float]]]:
        """Square -> (colour, type -> unlikeness of its patch to the type's learned ones)."""
        assert self.maps is not None and self.look is not None
        if self._bank is None or self._bank.stamp != board_read.PatchBank.stamp_of(self.look):
            self._bank = board_read.PatchBank.build(self.look, self._first_patches)
        if self._bank.by_shape:
            return {s: (c, dict(lk.best_type(self.look, lk.shape_of(
                self.look, self.maps, img, s, c), c, board_read.TYPES)))
                for s, c in colors.items()}
        out: dict[int, tuple[bool, dict[int, float]]] = {}
        for color in (True, False):
            squares = [s for s, c in colors.items() if c == color]
            if self._tops is not None and self._tops.color == color:
                costs = self._tops.costs(self.look, self.maps, img, squares)
            else:
                costs = self._bank.costs([lk.patch_of(self.look, self.maps, img, s, color)
                                          for s in squares], color)
            out.update(zip(squares, ((color, c) for c in costs), strict=True))
        return out


PALE = 1.05
"""An axis sample this much paler than the light squares and the learned white is a white
piece's lit top."""
WALL_WEIGHT = 0.2
"""Weight of a sample that shows the other square colour (a piece's wall, or a shadow on an
empty square) beside one that shows a piece's colour."""


def _gray_u8(image: np.ndarray) -> np.ndarray:
    """uint8 gray of a gray or RGB frame (what following the corners needs)."""
    out: np.ndarray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    return out


def _foreign(votes: np.ndarray, square: int) -> float:
    """Share of a square's samples that show a piece: of a piece's colour, or (weighed less,
    a shadow looks the same) of the other square colour."""
    del square
    return float(np.mean((votes == 2) | (votes == 3)) + WALL_WEIGHT * np.mean(votes == 4))


def _changed_squares(board: chess.Board, move: chess.Move
                     ) -> dict[int, tuple[chess.Piece | None, chess.Piece | None]]:
    """Square -> (piece before, piece after) for every square the move changes (from the
    move's own rules, without playing it: this runs for every legal move of every ply)."""
    piece = board.piece_at(move.from_square)
    assert piece is not None
    arrives = chess.Piece(move.promotion, piece.color) if move.promotion else piece
    out: dict[int, tuple[chess.Piece | None, chess.Piece | None]] = {
        move.from_square: (piece, None)}
    if board.is_castling(move):
        rank = chess.square_rank(move.from_square)
        king_side = chess.square_file(move.to_square) > chess.square_file(move.from_square)
        rook_from = chess.square(7 if king_side else 0, rank)
        rook_to = chess.square(5 if king_side else 3, rank)
        king_to = chess.square(6 if king_side else 2, rank)
        rook = board.piece_at(rook_from)
        out.pop(move.from_square)
        out.update({move.from_square: (piece, None), rook_from: (rook, None),
                    king_to: (None, piece), rook_to: (None, rook)})
        return out
    out[move.to_square] = (board.piece_at(move.to_square), arrives)
    if board.is_en_passant(move):
        victim = chess.square(chess.square_file(move.to_square),
                              chess.square_rank(move.from_square))
        out[victim] = (board.piece_at(victim), None)
    return out


def _placement_score(gray: np.ndarray, maps: SquareMaps, board: chess.Board) -> float:
    """How well a placement of the board fits the known position: the empty light and dark
    squares two tight groups, light above dark, white's pieces lighter than black's."""
    base = sampling.sample(gray[..., None], maps.base_px)[..., 0]
    med = np.median(base, axis=1)
    spread = np.median(np.abs(base - med[:, None]), axis=1)
    occupied = board.piece_map()
    empty = [s for s in chess.SQUARES if s not in occupied]
    light = [s for s in empty if (chess.square_file(s) + chess.square_rank(s)) % 2 == 1]
    dark = [s for s in empty if (chess.square_file(s) + chess.square_rank(s)) % 2 == 0]
    if not light or not dark:
        return -1e9
    ml, md = float(np.median(med[light])), float(np.median(med[dark]))
    dev = float(np.mean(np.abs(med[light] - ml)) + np.mean(np.abs(med[dark] - md)))
    tight = float(np.mean(spread[empty]))
    axis = sampling.sample(gray[..., None], maps.axis_px)[..., 0].mean(axis=1)
    whites = [s for s, p in occupied.items() if p.color == chess.WHITE]
    blacks = [s for s, p in occupied.items() if p.color == chess.BLACK]
    sep = float(np.median(axis[whites]) - np.median(axis[blacks])) if whites and blacks else 0.0
    return (ml - md) - 2.0 * dev - 2.0 * tight + 0.5 * sep
