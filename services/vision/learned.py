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
  piece is the type whose learned patch and shape are nearest (look.promoted_type), its
  radial view's (radial_view) for a colour that shows outlined where those do not tell the
  start pieces apart, its side view's obliquely (silhouette); refused when unclear.
- `read_board(image)`: every square, nearest the camera first (so a nearer piece's column is
  known when a farther square is read), empty or a colour, and the type by shape.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace

import chess
import cv2
import numpy as np

from schemas.messages import CameraIntrinsics
from services.vision import (
    board_check,
    board_pose,
    board_read,
    cast_shadow,
    learn_check,
    radial_view,
    sampling,
    silhouette,
)
from services.vision import look as lk
from services.vision.board_pose import BoardNotFound, BoardPose
from services.vision.off_centre import OffCentre
from services.vision.sampling import SquareMaps


class PositionMismatch(Exception):
    """The first image does not show the position it was said to show."""

    def __init__(self, squares: list[str], seen: str, faint: str = ""):
        self.squares = squares
        self.seen = seen
        super().__init__(
            f"the image does not show the given position at {', '.join(squares)} (seen {seen})"
            + (f"; {faint}" if faint else "")
        )


CHANGE_FRAC = 0.08
"""Share of a square's column that must change for the square to count as changed."""
EXTRA_FRAC = 0.03
"""A change blob outside a move's columns larger than this share of a square's projected area
is a desync."""
SHADOW_CHROMA = 0.012
"""Chromaticity distance (r, g, b over their sum) within which an RGB pixel has a square's
hue."""
SHADOW_REACH = 2
"""Squares (king steps) from a moved piece's squares within which its shadow may fall (a
tall piece under a lamp 40 degrees up casts one about two squares long)."""
SHADOW_ONE_WAY = 0.85
"""Share of a shadow blob's pixels that change the same way (all darker, or all lighter)."""
SHADOW_RATIO = 0.35
"""The most a shadow darkens (after / before): what the ambient and other lamps leave."""
PIECE_STEP = 1.6
"""A shadow may darken a square to this many times what a black piece on it shows (and no
deeper than SHADOW_RATIO where that is more)."""
MOVED_SIDE = 0.15
"""Share of a change blob's changed pixels on each side (darker, lighter) from which it is
judged as a shadow that moved (both sides a shadow's change) rather than one way."""
LIT_TOL = 0.25
"""How far from its square's learned colour the lit side of a moved shadow may be."""
SHADE_TOP = 0.75
"""A sample taken for its square in a shadow is at most this share of the square's colour
(paler ones may be a white piece, within 15 % of maple in gray)."""
AMBIGUOUS_CONF = 0.35
"""Below this confidence the best move and the runner-up are both judged by the look of every
square either changes: the one that fits is taken, neither or both is a refusal."""
PROMOTION_MIN_CONF = 0.25
"""Below this type confidence a promotion is refused (a desync naming its square), not
confirmed, on a cell whose start pieces are told apart (look.told_apart at least
TOLD_APART, the mover's colour's at least COLOUR_APART). It was 0.1 (no wrong type above 0.08
after 300 random plies) until bench_vision on paper.toml with 184 random plies before the
special moves (--plies 400 --per-kind 1, seed 1) read six black knights promoted on the first
rank as rooks at 0.11-0.21; over seeds 1-4 (707 promotions typed by the patch) none wrong from
0.25, and 39 right ones below it refused."""
PROMOTION_MIN_CONF_UNSURE = 0.4
"""The same on a cell whose start pieces are not told apart, each from the others where it
stands (the Staunton cell: its key light shapes a piece by where it stands, so the start
pieces are a poor model of a piece on the far ranks; wrong types were read up to 0.4)."""
PROMOTION_MIN_CONF_FEW = 0.5
"""The same while a type of the mover's colour has only the start position's patches (right
after learning the Staunton cell, white types were read wrong up to 0.43 at seeds 2 and 6,
right ones from 0.41; after the bench's 300 plies no wrong one above 0.3)."""
PROMOTION_MIN_CONF_FEW_APART = 0.3
"""The same on a cell whose start pieces are told apart (the paper cell: right after learning,
its promotions at every square, --per-kind 4, had 84 of 704 typed wrong, up to 0.28, 14 of
them above PROMOTION_MIN_CONF)."""
TOLD_APART = 0.55
"""Share of the start's rooks, bishops and knights typed right with their own exemplars
left out from which a cell's promotions are trusted down to PROMOTION_MIN_CONF (start images
at seeds 0-15: the paper cell 7 to 12 of 12, the Staunton cell 1 to 6)."""
COLOUR_APART = 0.5
"""... and the share of one colour's from which that colour's are (on the paper cell at
seeds 0-15 each colour 3 to 6 of 6; seed 20261228's fifth random cell, a dark board under a
lamp whose shadows are as dark as its black pieces, white 5 of 6 and black 2: it read a
black knight promoted on a1 as a rook at 0.23)."""
APPEARANCE_WEIGHT = 0.3
"""Score of one square that looks (or does not look) as a move leaves it, in changed-share
units."""
STILL_FRAC = 0.04
"""A square whose foot changed less than this since the last known image plainly did not
change (a board check: a moved piece's squares change 0.4-0.8 of theirs, a square the move
left alone up to 0.3 beside a re-centred piece, 0.0 where the magnet missed the piece)."""
CHECK_SEEN = 0.8
"""The first image is checked against its position on the squares seen at least this whole."""
LOW_AXIS = 2
"""Axis samples (the lowest) whose line of sight ends on an empty square itself (higher ones
then show what stands behind it)."""
SEEN_FRAC = 0.4
"""A square is read only where nearer pieces leave at least this share of its samples seen."""
WAY_STEP = 1.3
"""How much paler or darker than its square a piece must be for its coming or going to change
the square one way (_wrong_way)."""
PIECE_FRAC = 0.08
"""Share of a square's seen samples (base and axis) that show a piece's colour from which the
square counts as occupied (the smallest piece, shifted 8 mm, covers more)."""

PROMOTION_TYPES = (chess.QUEEN, chess.ROOK, chess.BISHOP, chess.KNIGHT)
SIDE_CONFIRM_CONF = 0.25
"""An oblique promotion's type is confirmed from this confidence of its side view (the gap
to the next type over that type's distance); below it the move is refused. It was 0.2 until
bench_vision on tournament.toml (--plies 400 --per-kind 1) confirmed two white knights as a
queen (seed 7, 0.23) and a bishop (seed 2, 0.22); from 0.25 none of seeds 1, 2, 3 and 7 is
wrong (39 of 465 right ones refused). Not higher: at 0.3 the refused knights keep no side
view, and later ones were read as queens at 0.31 and 0.5 (seed 7)."""
LEAN_TOL_DEG = 3.0
"""Degrees off vertical by which a promotion square may be seen beyond (or short of) every
start square of the mover's colour before its patch is trusted only from
PROMOTION_MIN_CONF_UNSURE."""
LIT_APART = 1.25
"""How many times farther from the lamp's foot (or nearer) than every start square of the
mover's colour a promotion square may lie before its patch is trusted only from
PROMOTION_MIN_CONF_FEW."""
STANDS_SHARE = 0.25
"""Share of a square's low samples showing a colour from which a piece of it stands there
(LearnedVision._stands: a pawn on its square 0.39 obliquely, a queen 0.55)."""
SIDE_FEW = 2
"""A promotion is typed by its side view only once the game has kept an outline of every
promotion type of the mover's colour, and this many of its knight (a type not kept cannot be
ruled out by the others' distances; a knight's outline changes as it turns: with one kept,
seed 20261227's fourth random cell read two knight promotions and five bishop ones, the
bishop never kept, as rook promotions), and of every type of the darker colour where the
first image shows cast shadows (learn_check.CAST_SHADOWS: from the side a dark piece's
outline takes in what is as dark behind it, and one kept may be a poor view of its type:
under seed 20261230's low lamps its second and sixth random cells had kept black's queen
once, from d8d7, and read 34 black promotions as another type, up to 0.81)."""
SIDE_KNIGHT_CONF = 0.35
"""The same where the knight ranks first or second: its kept outlines, turned every way, come
near another type's by chance (seed 20261228's second and fourth random cells confirmed two
bishops as knights, a knight as a bishop and a rook as a knight at 0.23-0.30, with 10-20
knight outlines kept)."""
SIDE_VIEW_TOL_DEG = 8.0
"""Degrees off vertical by which a promotion square may be seen beyond (or short of) every
kept outline of one of the mover's promotion types before its side view is trusted only from
SIDE_MIN_CONF_APART (the billboard shows more of a piece's top, foreshortened, the more it is
seen from above)."""
SIDE_MIN_CONF_APART = 0.55
"""The side view's floor there: seed 20261231's second and sixth random cells, whose kept
knight or queen outlines were all seen 9-10 degrees off the promotion square's view, read
a white knight as a queen at 0.31 and black queens and rooks as rooks and bishops at
0.34-0.47. The same floor holds for the darker colour while one of its promotion types has
fewer than SIDE_FEW outlines kept: seed 20261231's fourth random cell, under a lamp 0.43 m
up with one black bishop outline kept, read black bishop promotions as rooks at 0.27-0.39."""
SIDE_KEEP_CONF = 0.2
"""A promoted piece's side view is kept as its type's from this confidence."""
VIEW_MIN_CONF = 0.15
"""Below this type confidence of its radial view (radial_view) a promotion is refused, where
every type of the mover's colour has at least VIEW_FEW views kept. On the Staunton cell's
black promotions after the bench's 300 random plies (seeds 1-5) no wrong type was read above
0.03."""
VIEW_MIN_CONF_FEW = 0.35
"""The same while a type has fewer views (right after learning: the start position's two, the
queen's one; a knight's head turned another way than its start views' drew other types to
it: wrong types were read up to 0.2, at seeds 4 and 5). From 0.25: on bench_vision's plies
(special moves in sparse positions right after learning) the Staunton cell at seeds 1-3 read
one wrong type at 0.26 (147 right), and seven shapes-set cells under lamps (--randomize 4,
seeds 20261300-20261304) four at 0.30-0.34 (15 right); from 0.35 none (88 and 6 right)."""
VIEW_FEW = 4
"""Views of every type from which a colour's promotions take VIEW_MIN_CONF."""
SHADOW_AGREE_CONF = 0.3
"""A promotion whose patch is below its floor is confirmed where its cast shadow
(cast_shadow) names the same type and both type confidences are at least this. On the
Staunton cell's white promotions (seeds 1-6, 530 of them, and 352 right after learning at
seed 1) the highest a wrong type agreed at was 0.24 (a knight's shadow like a bishop's)."""
SHADOW_CLEAR_CONF = 0.5
"""... or where the shadow's type confidence is at least this and the patch's at least
SHADOW_CLEAR_PATCH (the same images: wrong knights agreed with the shadow at 0.45-0.5 and the
patch at 0.13, or the shadow above 0.5 and the patch at 0.07)."""
SHADOW_CLEAR_PATCH = 0.22
"""From 0.15: on bench_vision's special moves right after learning, the Staunton cell at seed 2
confirmed g7f8n as a bishop (patch 0.19, shadow 0.53), and a shapes-set cell under a lamp 1.6 m
up (--randomize 4 --seed 20261305) g7h8q as a rook (patch 0.18, shadow 0.91); of the 82 right
agreements there, 6 had the patch below 0.22 (refused now)."""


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


Anatomy = dict[int, tuple[chess.Piece | None, chess.Piece | None]]
"""Square -> (piece before, piece after) of every square a move changes."""


def _names(squares: list[int] | set[int]) -> list[str]:
    return sorted(chess.square_name(s) for s in squares)


def _placement_fen(placement: dict[int, chess.Piece]) -> str:
    b = chess.Board(None)
    for s, p in placement.items():
        b.set_piece_at(s, p)
    return b.board_fen()


class LearnedVision:
    """One cell's vision: pose, look and the last image."""

    square_change: np.ndarray | None = None
    """The last detection's changed share of each square's foot, by square (a1 = 0): what the
    recording's square heat and the overlay's changed squares show (set by detect_move)."""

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
        self._gains: tuple[np.ndarray, np.ndarray] = (np.ones((1, 1, 1)), np.ones((1, 1, 1)))
        """The last frame's light change (the least and the most factor, _changed)."""
        self._gain_exp: dict[bool, list[np.ndarray]] = {}
        """Per side, the recent exponents of its pieces' light change to the board's."""
        self._bank: board_read.PatchBank | None = None
        """The learned patches as read_board compares them (rebuilt as the look learns)."""
        self._first_patches: board_read.Patches = {}
        """The patches learned from the known position (the bank keeps them all game)."""
        self._off: OffCentre | None = None
        """How this cell's pieces' offsets are measured (chosen on first use,
        off_centre_measure)."""
        self._off_from: tuple[lk.Look, SquareMaps, np.ndarray, chess.Board] | None = None
        """What off_centre_measure chooses it from (the look as learned, its maps, image and
        position)."""
        self._promotion_floor = {c: PROMOTION_MIN_CONF_UNSURE for c in (chess.WHITE, chess.BLACK)}
        """Per colour, the type confidence below which a promotion is refused (learned with
        the look)."""
        self._tops: board_read.TopBank | None = None
        """The black pieces' cross-sections learned from the known position (read_board's
        types of black pieces: their walls, black too, lengthen their patches)."""
        self._sides = silhouette.SilhouetteBank()
        """Side views of the pieces confirmed moves put down (an oblique promotion's type)."""
        self._last_changed: np.ndarray | None = None
        """The last detection's change mask (what a side view is cut from)."""
        self._views = radial_view.ViewBank()
        """Radial views of the known position's pieces and of those confirmed moves put down."""
        self._by_view = {chess.WHITE: False, chess.BLACK: False}
        """Per colour, whether its promotions are typed by their radial view (learned: where
        the patch does not tell the start pieces apart and the colour shows outlined)."""
        self.heights: dict[tuple[bool, int], float] = {}
        """(colour, type) -> the tallest side view (squares) confirmed moves showed of it."""
        self._shadows: cast_shadow.Shadows | None = None
        """The lamp's foot and the start's back-rank shadows (learned on first use, _lamp)."""
        self._shadows_from: tuple[lk.Look, SquareMaps, np.ndarray, chess.Board] | None = None
        """What _lamp learns them from (the look as learned, its maps, image and position)."""
        self._foot: np.ndarray | None = None
        """Board-frame xy (metres) of the point under the lamp (learned on first use,
        _lamp_foot)."""
        self._foot_from: tuple[lk.Look, SquareMaps, np.ndarray, chess.Board] | None = None
        """What _lamp_foot learns it from (the same as _shadows_from)."""
        self._shadow_typing = False
        """Whether a promotion the patch leaves unclear may be typed by its shadow
        (_casts_shadows)."""
        self._cast_shadows = False
        """Whether the learning image shows cast shadows (learn_check.CAST_SHADOWS)."""
        self._known: tuple[np.ndarray, chess.Board, BoardPose] | None = None
        """The last image of a known position, with it and its pose (a detection's before-image,
        the image the conductor last verified, or one a check found right: _since_known)."""

    # --- learning ---------------------------------------------------------------------------

    def _check_size(self, image: np.ndarray) -> None:
        if image.shape[:2] != (self.intrinsics.height_px, self.intrinsics.width_px):
            raise BoardNotFound(
                f"image is {image.shape[1]}x{image.shape[0]} px, the camera's "
                f"intrinsics say {self.intrinsics.width_px}x"
                f"{self.intrinsics.height_px}"
            )

    def learn(self, image: np.ndarray, fen: str) -> None:
        """Find the board and learn its look from an image of `fen`'s position; BoardNotFound,
        look.CannotLearn or PositionMismatch (naming the squares) otherwise."""
        board = chess.Board(fen)
        self.find_pose(image, board)
        assert self.maps is not None
        self.look = lk.learn(image, self.maps, board)
        self._first_patches = {k: list(v) for k, v in self.look.patches.items()}
        self._tops = board_read.TopBank.learn(
            self.look, self.maps, lk.channels(image), board, chess.BLACK
        )
        self._off = None
        # the look as learned: a confirmed move re-measures the light of the squares it empties
        as_learned = replace(self.look, level=self.look.level.copy())
        self._off_from = (as_learned, self.maps, lk.channels(image), board.copy(stack=False))
        counts = lk.told_apart(self.look, self.maps, lk.channels(image), board)
        apart = lk.share(counts)
        self._promotion_floor = {
            c: PROMOTION_MIN_CONF
            if apart >= TOLD_APART and lk.share({c: counts[c]}) >= COLOUR_APART
            else PROMOTION_MIN_CONF_UNSURE
            for c in (chess.WHITE, chess.BLACK)
        }
        self._learn_views(image, board, apart)
        self._shadows = self._foot = None
        self._shadows_from = self._foot_from = self._off_from
        self._shadow_typing = self._casts_shadows(apart)
        empty = [s for s in chess.SQUARES if board.piece_at(s) is None]
        shade = learn_check.shadowed_share(self.look, self.maps, lk.channels(image), empty)
        self._cast_shadows = shade >= learn_check.CAST_SHADOWS
        wrong, seen = self._learn_check(image, board)
        if wrong:
            faint = self._faint(board, wrong)
            self.look = None
            raise PositionMismatch(_names(wrong), _placement_fen(seen), faint)

    def _faint(self, board: chess.Board, wrong: list[int]) -> str:
        """What a refused first image's error adds where a piece said to stand on a square it
        contradicts is of a colour less than look.MIN_CONTRAST gray levels from its square's
        (the same least gap as between the squares): such a piece may not show at all (a
        white pawn as pale as the light squares), and the position may be right."""
        assert self.look is not None
        pairs = sorted(
            {
                ("white" if p.color else "black", "light" if learn_check.is_light(sq) else "dark")
                for sq in wrong
                if (p := board.piece_at(sq)) is not None
            }
        )
        notes = [
            f"{piece} pieces are {g:.0f} gray levels from the {square} squares"
            for piece, square in pairs
            if (g := lk.gap(self.look, piece, square)) < lk.MIN_CONTRAST
        ]
        if not notes:
            return ""
        return f"{', '.join(notes)} (vision needs {lk.MIN_CONTRAST:.0f}): such a piece may not show"

    def _learn_views(self, image: np.ndarray, board: chess.Board, apart: float) -> None:
        """Which colours' promotions the radial view types (where the start pieces' patches
        are not told apart, `apart`, and the colour shows outlined), and their start views."""
        assert self.look is not None and self.maps is not None
        shown = radial_view.outlined(self.look)
        self._by_view = {c: apart < TOLD_APART and shown[c] for c in (chess.WHITE, chess.BLACK)}
        self._views = radial_view.ViewBank()
        if any(self._by_view.values()):
            self._views.learn(self.look, self.maps, lk.channels(image), board)

    def _casts_shadows(self, apart: float) -> bool:
        """Whether a promotion may be typed by its cast shadow: the start pieces' patches are
        not told apart (`apart`) and the camera sees a promotion square from nearly above
        (obliquely the side view types it)."""
        assert self.maps is not None
        ranks = [q for q in chess.SQUARES if chess.square_rank(q) in (0, 7)]
        maps = self.maps
        return apart < TOLD_APART and not all(silhouette.oblique(maps, q) for q in ranks)

    def _lamp_foot(self) -> np.ndarray | None:
        """The lamp's foot (None where the cell has no lamp), learned on first use (a
        promotion typed by its patch) from the learning image as learned."""
        if self._foot_from is not None:
            self._foot = cast_shadow.lamp_foot(*self._foot_from)
            self._foot_from = None
        return self._foot

    def _lamp(self) -> cast_shadow.Shadows | None:
        """The lamp's foot and the start's back-rank shadows, learned on first use (a
        promotion the patch leaves unclear, where shadows may type it) from the learning
        image as learned: 0.25-0.33 s of CPU, more than the look takes."""
        if self._shadows_from is not None:
            foot = self._lamp_foot()
            self._shadows = (
                None if foot is None else cast_shadow.learn(*self._shadows_from, foot=foot)
            )
            self._shadows_from = None
        return self._shadows

    def _lit_apart(self, color: bool, square: int) -> bool:
        """Whether `square` lies more than LIT_APART times farther from the lamp's foot, or
        nearer, than every square of `color`'s start ranks, where its patches were learned
        (a low lamp lights a piece's top and walls by its elevation there: under seed
        20261230's fifth random cell's lamp, 0.41 m high beside white's side, white's
        promotions on the eighth rank, twice as far from its foot as the first, were typed
        wrong as often as right, up to 0.46, and 12 were confirmed as rooks); False where
        the cell has no lamp."""
        assert self.maps is not None
        foot = self._lamp_foot()
        if foot is None:
            return False
        side = self.maps.pose.square_m

        def far(sq: int) -> float:
            return float(np.linalg.norm(np.array(sampling.square_xy(sq, side)) - foot))

        near, farthest = _start_range(color, far)
        return far(square) > LIT_APART * farthest or far(square) < near / LIT_APART

    def _learn_check(
        self, image: np.ndarray, board: chess.Board
    ) -> tuple[list[int], dict[int, chess.Piece]]:
        """check's answer for the image vision learns from: the squares seen nearly whole
        where the image contradicts `board` (learn_check: shadows and a piece's lit walls
        are no contradiction), and the blind read for the refusal's text."""
        self._empty = [s for s in chess.SQUARES if board.piece_at(s) is None]
        assert self.look is not None and self.maps is not None
        want = set(board.piece_map())
        seen_whole = [s for s in chess.SQUARES if self._seen_share(s, want) >= CHECK_SEEN]
        wrong = learn_check.contradictions(
            self.look, self.maps, lk.channels(image), board, seen_whole
        )
        return wrong, (self.read_board(image) if wrong else board.piece_map())

    def check(
        self, image: np.ndarray, board: chess.Board
    ) -> tuple[list[int], dict[int, chess.Piece]]:
        """The squares where this image contradicts `board`'s position (board_check: empty or
        occupied, the piece's colour, a nearer piece's head no contradiction), and the
        position as the image shows it: `board`'s, the blind read on those squares. Only
        squares seen nearly whole are checked: a piece half hidden behind a nearer one may
        show only walls as pale as the square behind it."""
        self._check_size(image)
        _, _, look = self._ready()
        self._follow(_gray_u8(image))
        assert self.maps is not None
        img = lk.channels(image)
        look.gain = board_read.frame_gain(look, self.maps, img)
        self._empty = [s for s in chess.SQUARES if board.piece_at(s) is None]
        reach = board_check.Reach(self.maps, self.heights)
        since, shaded = self._since_known(img, board)
        wrong = [
            s
            for s in chess.SQUARES
            if (
                since[s] != board.piece_at(s)
                if s in since
                else s not in shaded and self._contradicts(img, board, s, reach)
            )
        ]
        if not wrong:
            self._known = (image, board.copy(), self.pose)  # type: ignore[assignment]
        shown = board.piece_map()
        if wrong:
            seen = self.read_board(image)
            for s in wrong:
                shown.pop(s, None)
                piece = since[s] if s in since else seen.get(s)
                if piece is not None:
                    shown[s] = piece
        return wrong, shown

    def _since_known(
        self, img: np.ndarray, board: chess.Board
    ) -> tuple[dict[int, chess.Piece | None], set[int]]:
        """What the squares that have not changed since the last known image hold: what they
        held then. A square whose foot changed less than a detection's change (CHANGE_FRAC)
        where `board` agrees with that image, or that plainly did not change (STILL_FRAC)
        where it does not: a camera's image is evidence of what changed, the position before
        it is known. So a boxwood knight on maple, that reads as the square in gray, is still
        there, and a piece the magnet missed still stands where it stood. Also the empty
        squares where what changed is a shadow that came or went (_shadows_cast)."""
        if self._known is None:
            return {}, set()
        ref, ref_board, ref_pose = self._known
        assert self.maps is not None
        kept = (self._gains, {c: list(v) for c, v in self._gain_exp.items()})
        ref_img = lk.channels(self._in_pose(ref, ref_pose))
        changed = self._changed(ref_img, img, self.maps, ref_board)
        shaded = self._shadows_cast(changed, ref_img, img, board)
        self._gains, self._gain_exp = kept
        frac = self._square_changes(changed, self.maps, ref_board)
        since = {
            s: ref_board.piece_at(s)
            for s in chess.SQUARES
            if frac[s] < (CHANGE_FRAC if ref_board.piece_at(s) == board.piece_at(s) else STILL_FRAC)
        }
        return since, shaded

    def _shadows_cast(
        self, changed: np.ndarray, ref_img: np.ndarray, img: np.ndarray, board: chess.Board
    ) -> set[int]:
        """The squares `board` leaves empty, within SHADOW_REACH of a piece it puts down,
        whose foot has darkened since the known image as a shadow darkens a square
        (_shade_change, to the square's shadow floor), or changed as a shadow that moved with
        its piece (_shade_moved): under a low lamp a moved piece's long shadow reads as a
        black piece. A piece put down there darkens the square by more than a shadow's
        factor, or lightens it."""
        assert self.maps is not None
        occupied = list(board.piece_map())
        out: set[int] = set()
        for q in chess.SQUARES:
            r0, c0, m = self.maps.feet[q]
            near = any(0 < chess.square_distance(p, q) <= SHADOW_REACH for p in occupied)
            if not m.size or board.piece_at(q) is not None or not near:
                continue
            win = np.s_[r0 : r0 + m.shape[0], c0 : c0 + m.shape[1]]
            sel = m & (changed[win] > 0)
            before, after = ref_img[win][sel], img[win][sel]
            if not sel.any():
                continue
            floor = self._shadow_floor(q)
            # only a shadow come: a white piece put on a light square lightens it by a
            # shadow's factor, as a shadow gone does
            darker = float(np.median(after.mean(axis=1) - before.mean(axis=1))) < 0.0
            if (darker and self._shade_change(before, after, floor)) or self._shade_moved(
                before, after, q, floor
            ):
                out.add(q)
        return out

    def _contradicts(
        self, img: np.ndarray, board: chess.Board, square: int, reach: board_check.Reach
    ) -> bool:
        """Whether `square`, seen at least CHECK_SEEN whole, contradicts `board` there."""
        assert self.maps is not None
        occupied = set(board.piece_map())
        pts = np.concatenate([self.maps.base_px[square], self.maps.axis_px[square]])
        hidden = lk.occluded(self.maps, occupied, square, pts)
        if 1.0 - float(hidden.mean()) < CHECK_SEEN:
            return False
        gray = img.shape[2] == 1
        piece = board.piece_at(square)
        if piece is None:  # higher axis samples of an empty square show what lies behind it
            keep = self.maps.base_px.shape[1] + LOW_AXIS
            pts, hidden = pts[:keep], hidden[:keep]
        on_dark = (chess.square_file(square) + chess.square_rank(square)) % 2 == 0
        # in gray a boxwood piece on maple shows as the square; what is uneven is no empty
        # square (as learning asks: learn_check.uneven)
        stands = (
            gray
            and piece is not None
            and self.look is not None
            and learn_check.uneven(self.look, self.maps, img, square, occupied - {square})
            >= learn_check.UNEVEN_FRAC
        )
        return board_check.contradicts(
            self._classes(img, square, pts, piece is None, gray),
            ~hidden,
            reach.heads(board, square, pts),
            piece,
            white_on_dark_gray=gray and on_dark and piece is not None and piece.color,
            stands=stands,
        )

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
            raise BoardNotFound(
                "no chequer board found: the corners found do not place a "
                "whole 8x8 board inside the image"
            )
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
        ref = cv2.cornerSubPix(
            gray,
            pred.reshape(-1, 1, 2).copy(),
            (win, win),
            (-1, -1),
            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.05),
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

    def _in_pose(self, image: np.ndarray, pose: BoardPose) -> np.ndarray:
        """An image taken at `pose` as the camera at its present pose would see the board."""
        if pose is self.pose:
            return image
        h = self._ground_h(self.pose) @ np.linalg.inv(self._ground_h(pose))  # type: ignore[arg-type]
        return cv2.warpPerspective(image, h, image.shape[1::-1], borderMode=cv2.BORDER_REPLICATE)

    def _ground_h(self, pose: BoardPose) -> np.ndarray:
        s = self.square_m
        pts = np.array([[-4 * s, -4 * s], [4 * s, -4 * s], [4 * s, 4 * s], [-4 * s, 4 * s]])
        img = pose.project(np.concatenate([pts, np.zeros((4, 1))], axis=1))
        return cv2.getPerspectiveTransform(pts.astype(np.float32), img.astype(np.float32))

    def _ready(self) -> tuple[BoardPose, SquareMaps, lk.Look]:
        if self.pose is None or self.maps is None or self.look is None:
            raise BoardNotFound(
                "vision has not learned the board yet: send the first image of a known position"
            )
        return self.pose, self.maps, self.look

    def detect_move(self, fen_before: str, before: np.ndarray, after: np.ndarray) -> MoveResult:
        """The legal move between two images, or a desync."""
        self._check_size(after)
        pose0, _, look = self._ready()
        board = chess.Board(fen_before)
        self._known = (before, board.copy(), pose0)
        self._follow(_gray_u8(after))
        b_img, a_img = lk.channels(self._in_pose(before, pose0)), lk.channels(after)
        maps = self.maps
        assert maps is not None
        self._empty = [s for s in chess.SQUARES if board.piece_at(s) is None]
        lk.set_gain(look, maps, a_img, self._empty)
        changed = self._changed(b_img, a_img, maps, board)
        self._last_changed = changed
        frac = self.square_change = self._square_changes(changed, maps, board)
        touched = {s for s in chess.SQUARES if frac[s] >= CHANGE_FRAC}
        scores, anatomy = self._score_moves(
            board, frac, touched, a_img, self._shadowy(changed, b_img, a_img, touched)
        )
        if not scores:
            return MoveResult(
                None,
                0.0,
                None,
                0.0,
                tuple(_names(touched)),
                "no legal move in the position",
                scores,
            )
        if not touched:
            return MoveResult(None, 0.0, None, 0.0, (), "nothing changed", scores)
        ranked = sorted(scores, key=lambda u: scores[u], reverse=True)
        best = ranked[0]
        others = [u for u in ranked[1:] if u[:4] != best[:4]]
        runner = others[0] if others else None
        if scores[best] <= 0.0:
            # what changed outweighs what the best move changes: a guess, not a read
            return MoveResult(
                None,
                0.0,
                best,
                0.0,
                tuple(_names(touched)),
                f"no legal move explains the changes at {', '.join(_names(touched))} "
                f"(the best, {best}, scores {scores[best]:.2f})",
                scores,
            )
        hidden = self._hidden_rival(best, board, frac, anatomy, a_img)
        if hidden is not None:
            return _hidden_refusal(best, hidden, anatomy, scores)
        rivals = _rival_squares(best, others, scores, anatomy)
        refusal = self._refusal(
            best, board, frac, touched, anatomy[best], changed, b_img, a_img, rivals
        )
        if refusal is not None:
            return replace(refusal, scores=scores)
        return self._confirm(best, runner, scores, anatomy, board, a_img)

    def _square_changes(
        self, changed: np.ndarray, maps: SquareMaps, board: chess.Board
    ) -> np.ndarray:
        """Per square, the changed share of its foot (of its own part of the column where
        nearer pieces, standing before and after, hide nearly all of its foot)."""
        foot = maps.column_sum(changed, "foot") / np.maximum(maps.column_area("foot"), 1.0)
        col = maps.column_sum(changed, "own") / np.maximum(maps.column_area("own"), 1.0)
        occupied_before = set(board.piece_map())
        frac: np.ndarray = foot.copy()
        for s in chess.SQUARES:
            if col[s] >= CHANGE_FRAC and foot[s] < CHANGE_FRAC:
                hidden = lk.occluded(maps, occupied_before - {s}, s, maps.base_px[s])
                if hidden.mean() > 0.85:
                    frac[s] = col[s]
        return frac

    def _score_moves(
        self,
        board: chess.Board,
        frac: np.ndarray,
        touched: set[int],
        a_img: np.ndarray,
        shadowy: set[int],
    ) -> tuple[dict[str, float], dict[str, Anatomy]]:
        """Every legal move's score: the changed share of the squares it changes, less what
        changed that it does not explain (the squares behind the ones it changes may change
        with them: a piece hides their feet; an empty square near them that changed as a
        shadow does is its piece's shadow); the best few also by the look of the squares
        they change."""
        assert self.maps is not None
        scores: dict[str, float] = {}
        anatomy: dict[str, Anatomy] = {}
        for move in board.legal_moves:
            ch = _changed_squares(board, move)
            anatomy[move.uci()] = ch
            explained = set(ch).union(*(self.maps.hides[s] for s in ch))
            explained |= {
                q
                for q in shadowy - explained
                if board.piece_at(q) is None
                and min(chess.square_distance(q, m) for m in ch) <= SHADOW_REACH
            }
            scores[move.uci()] = float(
                sum(frac[s] - CHANGE_FRAC for s in ch) - sum(frac[s] for s in touched - explained)
            )
        for u in sorted(scores, key=lambda u: scores[u], reverse=True)[:6]:
            if scores[u] > 0:
                scores[u] += APPEARANCE_WEIGHT * self._fits(a_img, board, anatomy[u])
        return scores, anatomy

    def _hidden_rival(
        self,
        best: str,
        board: chess.Board,
        frac: np.ndarray,
        anatomy: dict[str, Anatomy],
        a_img: np.ndarray,
    ) -> str | None:
        """A legal move other than `best` that `best` explains only as hidden behind its own
        squares, whose destination `best`'s pieces hide (the look cannot rule it out), whose
        own squares changed more (mean changed share), and that leaves `best`'s destination
        without a clear piece of the mover's colour (_stands): None when none is.

        From a low camera a piece on the nearer file hides the farther file's feet, so a move
        there explains any change behind it. Under a lamp beside the a-file the true e2e4
        cast its shadow on f4, and f2f4, which explained e2 and e4 as hidden behind f2 and
        f4, was confirmed; yet e2 and e4 had changed more than f2 and f4. A foot that a
        nearer piece comes to hide or leaves changes less than the square that piece comes
        to or leaves."""
        assert self.maps is not None
        mine = set(anatomy[best])
        behind = set().union(*(self.maps.hides[s] for s in mine))
        own = float(np.mean([frac[s] for s in mine]))
        after = board.copy(stack=False)
        after.push(chess.Move.from_uci(best))
        occupied = set(after.piece_map())
        for u, ch in anatomy.items():
            extra = set(ch) - mine
            if u[:4] == best[:4] or not extra or not extra <= behind:
                continue
            if any(frac[s] < CHANGE_FRAC for s in ch) or float(np.mean(frac[list(ch)])) < own:
                continue
            if self._seen_share(chess.Move.from_uci(u).to_square, occupied) >= SEEN_FRAC:
                continue
            if not self._stands(a_img, board, u, chess.Move.from_uci(best).to_square):
                return u
        return None

    def _stands(self, img: np.ndarray, board: chess.Board, uci: str, square: int) -> bool:
        """Whether a piece of the mover's colour clearly stands on `square` where `uci` leaves
        it empty: STANDS_SHARE of its low samples (learned._votes) that `uci`'s pieces leave
        seen show that colour. The queen's h5b5, seen beside the h-file, hid a5 whole and a5
        changed more than b5, but b5 showed her (0.55 of its samples; a neighbour's pawn body
        seen through an empty square's 0.13-0.14)."""
        after = board.copy(stack=False)
        after.push(chess.Move.from_uci(uci))
        votes = self._votes(img, square, set(after.piece_map()), low=True)
        mover = 2 if board.turn == chess.WHITE else 3
        return votes is not None and float(np.mean(votes == mover)) >= STANDS_SHARE

    def _refusal(
        self,
        uci: str,
        board: chess.Board,
        frac: np.ndarray,
        touched: set[int],
        ch: Anatomy,
        changed: np.ndarray,
        b_img: np.ndarray,
        a_img: np.ndarray,
        rivals: frozenset[int] = frozenset(),
    ) -> MoveResult | None:
        """The desync reply when `uci` cannot be confirmed (a square it changes did not
        change or does not look as it leaves it, or a change it does not explain), else
        None. `rivals`: squares other candidate moves fill (a change there is no shadow)."""
        assert self.maps is not None
        missing = [s for s in ch if frac[s] < CHANGE_FRAC]
        if missing:
            return MoveResult(
                None,
                0.0,
                uci,
                0.0,
                tuple(_names(touched | set(missing))),
                f"no legal move explains the changes at {', '.join(_names(touched))}",
                {},
            )
        # a changed square behind the move's, that it says still holds its piece, must show
        # it: under a low lamp the f2 pawn's shadow left g2 and fell on g4 as it went
        # f2f4, and g2g4 (its f4 pawn over g4, the g2 ground behind h2's pawn) was confirmed
        behind = {
            q
            for q in touched - set(ch)
            if board.piece_at(q) is not None and any(q in self.maps.hides[m] for m in ch)
        }
        bad = self._misfits(a_img, board, uci, set(ch) | behind)
        bad += [q for q in self._wrong_way(changed, b_img, a_img, ch) if q not in bad]
        extra = self._extra_changes(changed, self.maps, list(ch), b_img, a_img, board, uci, rivals)
        if bad or extra:
            what = []
            if bad:
                what.append(f"{uci} does not fit {', '.join(_names(bad))}")
            if extra:
                what.append(f"changes at {', '.join(_names(extra))} that {uci} does not explain")
            return MoveResult(
                None, 0.0, uci, 0.0, tuple(_names(set(bad) | extra)), "; ".join(what), {}
            )
        return None

    def _confirm(
        self,
        best: str,
        runner: str | None,
        scores: dict[str, float],
        anatomy: dict[str, Anatomy],
        board: chess.Board,
        a_img: np.ndarray,
    ) -> MoveResult:
        """The reply for a move that passed its checks: its confidence and margin, a close
        runner-up judged against it, a promotion's type; what it shows is kept."""
        assert self.maps is not None and self.look is not None
        ch = anatomy[best]
        s1, s2 = scores[best], (scores[runner] if runner else 0.0)
        conf = float(np.clip((s1 - max(s2, 0.0)) / max(abs(s1), 1e-9), 0.0, 1.0))
        margin = s1 - s2
        if runner is not None and conf < AMBIGUOUS_CONF and s2 > 0:
            # Close: each is judged on the squares either changes, as it would leave them
            # (the one that moved a piece that still stands there does not fit).
            both = set(ch) | set(anatomy[runner])
            if not self._misfits(a_img, board, runner, both):
                unfit = self._misfits(a_img, board, best, both)
                if not unfit:
                    # nearer pieces hide what would tell them apart: ask again, never guess
                    return MoveResult(
                        None,
                        conf,
                        runner,
                        0.0,
                        tuple(_names(both)),
                        f"{best} or {runner}: the images do not tell them "
                        f"apart (confidence {conf:.2f})",
                        scores,
                        margin,
                    )
                best, runner, ch = runner, best, anatomy[runner]
                s1, s2 = s2, s1
                conf = float(np.clip((s1 - max(s2, 0.0)) / max(abs(s1), 1e-9), 0.0, 1.0))
                # told apart by their look: the margin is the look's (APPEARANCE_WEIGHT per
                # square the other does not fit), the scores ranked them the other way
                margin = APPEARANCE_WEIGHT * len(unfit)
        if chess.Move.from_uci(best).promotion:
            typed = self._type_promotion(best, board, a_img, conf, margin, runner)
            if isinstance(typed, MoveResult):
                return replace(typed, scores=scores)
            best, conf, margin, runner = typed
        self._keep_side_view(best, board, a_img, conf)
        self._keep_height(best, board, a_img)
        # legality names the type of every moved piece but a promoted one, which _refine
        # keeps no exemplar of
        after_board = board.copy(stack=False)
        after_board.push(chess.Move.from_uci(best))
        self._refine(
            a_img,
            after_board,
            chess.Move.from_uci(best),
            [s for s, (_, a) in ch.items() if a is None],
        )
        self._empty = [s for s in chess.SQUARES if after_board.piece_at(s) is None]
        return MoveResult(best, conf, runner, 1.0 - conf, (), "", scores, margin)

    def _promotion(
        self,
        best: str,
        board: chess.Board,
        a_img: np.ndarray,
        conf: float,
        margin: float,
        runner: str | None,
    ) -> tuple[str, float, float, str | None]:
        """A promotion with the type whose learned patch is nearest; the type's confidence
        and margin bound the move's."""
        assert self.maps is not None and self.look is not None
        move = chess.Move.from_uci(best)
        types = lk.promoted_type(
            self.look,
            lk.patch_of(self.look, self.maps, a_img, move.to_square, board.turn),
            lk.shape_of(self.look, self.maps, a_img, move.to_square, board.turn),
            board.turn,
            (chess.QUEEN, chess.ROOK, chess.BISHOP, chess.KNIGHT),
        )
        return _bounded(_ranked_type(best, types, 1.0), conf, margin, runner)

    def _view_floor(self, color: bool) -> float:
        """The radial view's type confidence below which a promotion is refused: higher while
        a type of the colour has few views kept (right after learning)."""
        few = self._views.fewest(color, PROMOTION_TYPES) < VIEW_FEW
        return VIEW_MIN_CONF_FEW if few else VIEW_MIN_CONF

    def _patch_floor(self, color: bool, kinds: tuple[int, ...]) -> float:
        """The patch's type confidence below which a promotion is refused: the learned floor;
        PROMOTION_MIN_CONF_FEW_APART on a cell whose start pieces are told apart while one of
        `kinds` (the read type and the runner-up) has fewer than VIEW_FEW patches (the start
        position's alone), PROMOTION_MIN_CONF_FEW on one whose are not while any type of the
        colour has."""
        assert self.look is not None
        kept = {t: len(self.look.patches.get((color, t), [])) for t in PROMOTION_TYPES}
        floor = self._promotion_floor[color]
        if floor < PROMOTION_MIN_CONF_UNSURE:
            few = min(kept[t] for t in kinds) < VIEW_FEW
            return PROMOTION_MIN_CONF_FEW_APART if few else floor
        few = min(kept.values()) < VIEW_FEW
        return PROMOTION_MIN_CONF_FEW if few else floor

    def _promotion_by_view(
        self,
        best: str,
        board: chess.Board,
        a_img: np.ndarray,
        conf: float,
        margin: float,
        runner: str | None,
    ) -> tuple[str, float, float, str | None]:
        """A promotion with the type whose kept radial view is nearest; the type's confidence
        (the gap to the next type over its distance) and margin bound the move's. No view of
        any promotion type kept (a kings-and-pawns position): confidence 0, a type unclear."""
        assert self.maps is not None and self.look is not None
        move = chess.Move.from_uci(best)
        view = radial_view.view_of(self.look, self.maps, a_img, move.to_square, board.turn)
        types = self._views.rank(view, board.turn, PROMOTION_TYPES)
        if not types:
            return best, 0.0, 0.0, runner
        return _bounded(_ranked_type(best, types, types[0][1]), conf, margin, runner)

    def _side_view(
        self, board: chess.Board, move: chess.Move, a_img: np.ndarray
    ) -> silhouette.Silhouette | None:
        """The side view of the piece `move` puts down (None where the camera looks from
        nearly above it, or no change mask is at hand)."""
        assert self.maps is not None and self.look is not None
        if self._last_changed is None or not silhouette.oblique(self.maps, move.to_square):
            return None
        after = board.copy(stack=False)
        after.push(move)
        occupied = set(board.piece_map()) | set(after.piece_map())
        return silhouette.silhouette_of(
            self.look, self.maps, self._last_changed, a_img, move.to_square, board.turn, occupied
        )

    def _type_promotion(
        self,
        best: str,
        board: chess.Board,
        a_img: np.ndarray,
        conf: float,
        margin: float,
        runner: str | None,
    ) -> tuple[str, float, float, str | None] | MoveResult:
        """An oblique promotion's type by its side view (the nearest learned outline of the
        mover's colour, or the one type not yet seen when the outline is beyond every seen
        one's height); a refusal when the side views do not tell the types apart; the patch
        (_promotion) where the view is from above, and obliquely before the game has shown a
        side view of the mover's colour (refused below SIDE_CONFIRM_CONF there too)."""
        move = chess.Move.from_uci(best)
        sil = self._side_view(board, move, a_img)
        if sil is None and self._by_view[board.turn]:
            typed = self._promotion_by_view(best, board, a_img, conf, margin, runner)
            kind = chess.Move.from_uci(typed[0]).promotion or chess.QUEEN
            lone = _lone_under_promotion(kind, len(self._views.kept.get((board.turn, kind), [])))
            if lone is not None:
                return _lone_exemplar_refusal(typed, lone, "radial view")
            floor = self._view_floor(board.turn)
            if self._leans_apart(board.turn, move.to_square):
                floor = max(floor, PROMOTION_MIN_CONF_UNSURE)
            if typed[1] < floor:
                return _unclear_promotion(
                    typed[0], typed[3], typed[1], typed[2], "radial view", floor
                )
            return typed
        if sil is None or not any(c == board.turn for c, _ in self._sides.kept):
            return self._by_patch(best, board, a_img, (conf, margin, runner), sil is None)
        ranked, novel = self._sides.rank(sil, board.turn, PROMOTION_TYPES)
        if novel is not None:
            return best[:4] + chess.piece_symbol(novel), min(conf, SIDE_KEEP_CONF), margin, runner
        few = self._too_few_sides(best, board.turn)
        if few is not None:
            return few
        typed = _ranked_type(best, ranked, 0.0)
        uci, type_conf, type_margin, other = typed
        knight = chess.KNIGHT in [t for t, _ in ranked[:2]]
        floor = SIDE_KNIGHT_CONF if knight else SIDE_CONFIRM_CONF
        if self._lone_dark_side(board.turn) or self._viewed_apart(board.turn, move.to_square):
            floor = max(floor, SIDE_MIN_CONF_APART)
        if type_conf < floor:
            return _unclear_promotion(uci, other, type_conf, type_margin, "side view", floor)
        return _bounded(typed, conf, margin, runner)

    def _apart_floor(self, color: bool, square: int, floor: float) -> float:
        """The patch's `floor`, raised where the start pieces, where the patches of `color`
        were learned, are a poor model of a piece on `square`: to PROMOTION_MIN_CONF_UNSURE
        where the camera sees it leaning apart (_leans_apart), to PROMOTION_MIN_CONF_FEW
        where the lamp lights it apart (_lit_apart)."""
        if self._leans_apart(color, square):
            floor = max(floor, PROMOTION_MIN_CONF_UNSURE)
        if self._lit_apart(color, square):
            floor = max(floor, PROMOTION_MIN_CONF_FEW)
        return floor

    def _lone_dark_side(self, color: bool) -> bool:
        """Whether `color` is the darker one and a promotion type of it has fewer than
        SIDE_FEW outlines kept (from the side a dark piece's outline takes in what is as dark
        behind it, so one kept outline may be a poor view of its type)."""
        kept = self._sides.kept
        few = any(len(kept.get((color, t), [])) < SIDE_FEW for t in PROMOTION_TYPES)
        return few and self._is_darker(color)

    def _is_darker(self, color: bool) -> bool:
        """Whether `color`'s learned pieces are the darker ones."""
        return self.look is not None and lk.darker(self.look) == color

    def _viewed_apart(self, color: bool, square: int) -> bool:
        """Whether the camera sees `square` more than SIDE_VIEW_TOL_DEG farther off vertical,
        or nearer, than every kept outline of one of `color`'s promotion types."""
        seen = self._off_vertical(square)
        return any(
            min(abs(d - seen) for d in views) > SIDE_VIEW_TOL_DEG
            for t in PROMOTION_TYPES
            if (views := self._sides.views_deg((color, t)))
        )

    def _off_vertical(self, square: int) -> float:
        """Degrees off vertical at which the camera sees `square`'s centre."""
        assert self.maps is not None
        cam, side = self.maps.pose.camera_m, self.maps.pose.square_m
        x, y = sampling.square_xy(square, side)
        return float(np.degrees(np.arctan2(np.hypot(cam[0] - x, cam[1] - y), abs(cam[2]))))

    def _leans_apart(self, color: bool, square: int) -> bool:
        """Whether the camera sees `square` more than LEAN_TOL_DEG farther off vertical, or
        nearer vertical, than every square of `color`'s start ranks, where its patches were
        learned (a patch turns with its lean's direction, but one leaning more shows walls
        its exemplars did not, one leaning less hides them: from a camera 0.15 m towards
        black's side, seed 20261228's first random cell read black knights and rooks
        promoted on the first rank as bishops at confidence 0.10-0.24, and from one 0.08 m
        towards white's its fifth read black knights as rooks)."""
        least, most = _start_range(color, self._off_vertical)
        seen = self._off_vertical(square)
        return seen > most + LEAN_TOL_DEG or seen < least - LEAN_TOL_DEG

    def _too_few_sides(self, best: str, color: bool) -> MoveResult | None:
        """The refusal of a promotion while the game has kept no side view of one of the
        mover's promotion types, or fewer than SIDE_FEW of its knight (of every type, for the
        darker colour under cast shadows); else None."""
        kept = {t: len(self._sides.kept.get((color, t), [])) for t in PROMOTION_TYPES}
        shaded = self._cast_shadows and self._is_darker(color)
        need = {t: SIDE_FEW if t == chess.KNIGHT or shaded else 1 for t in kept}
        if all(n >= need[t] for t, n in kept.items()):
            return None
        counts = ", ".join(f"{chess.piece_name(t)} {n}" for t, n in kept.items())
        return MoveResult(
            None,
            0.0,
            None,
            0.0,
            (best[2:4],),
            f"{best[:4]}: too few side views kept to type the promoted piece ({counts}; "
            f"needed: {', '.join(f'{chess.piece_name(t)} {n}' for t, n in need.items())})",
            {},
        )

    def _by_patch(
        self,
        best: str,
        board: chess.Board,
        a_img: np.ndarray,
        move_read: tuple[float, float, str | None],
        above: bool,
    ) -> tuple[str, float, float, str | None] | MoveResult:
        """The promotion typed by its patch, refused below the floor (obliquely the start
        position's patches are those of pieces half hidden by the one in front: only a clear
        patch is taken); from above, below the floor, by the patch and the cast shadow
        agreeing (_by_shadow). `move_read`: the move's confidence, margin and runner-up.
        Obliquely (before the game has shown a side view of the mover's colour) refused on a
        cell whose start patches do not tell the types apart (_unsided_refusal)."""
        if not above and self._promotion_floor[board.turn] >= PROMOTION_MIN_CONF_UNSURE:
            return _unsided_refusal(best, move_read[2], *move_read[:2])
        typed = self._promotion(best, board, a_img, *move_read)
        kinds = tuple(chess.Move.from_uci(u).promotion or chess.QUEEN for u in typed[::3] if u)
        assert self.look is not None
        lone = _lone_under_promotion(
            kinds[0], len(self.look.patches.get((board.turn, kinds[0]), []))
        )
        if lone is not None:
            return _lone_exemplar_refusal(typed, lone, "patch")
        floor = self._patch_floor(board.turn, kinds)
        floor = floor if above else max(floor, SIDE_CONFIRM_CONF)
        floor = self._apart_floor(board.turn, chess.Move.from_uci(best).to_square, floor)
        rescue = typed[1] < floor and above and self._shadow_typing
        shadow = self._by_shadow(typed, a_img) if rescue else None
        if shadow is not None:
            return shadow
        if typed[1] < floor:
            return _unclear_promotion(typed[0], typed[3], typed[1], typed[2], "patch", floor)
        return typed

    def _by_shadow(
        self, typed: tuple[str, float, float, str | None], a_img: np.ndarray
    ) -> tuple[str, float, float, str | None] | None:
        """The patch's type `typed` (bounded by the move's) where the promoted piece's cast
        shadow names the same type and both type confidences reach SHADOW_AGREE_CONF, or the
        shadow's SHADOW_CLEAR_CONF and the patch's SHADOW_CLEAR_PATCH; its confidence and
        margin the lesser of the two; None otherwise."""
        assert self.maps is not None and self.look is not None
        shadows = self._lamp()
        if shadows is None:
            return None
        square = chess.parse_square(typed[0][2:4])
        ranked = cast_shadow.rank(shadows, self.look, self.maps, a_img, square, PROMOTION_TYPES)
        if len(ranked) < 2:
            return None
        shadow = _ranked_type(typed[0], ranked, 0.0)
        both = min(shadow[1], typed[1]) >= SHADOW_AGREE_CONF
        clear = shadow[1] >= SHADOW_CLEAR_CONF and typed[1] >= SHADOW_CLEAR_PATCH
        if shadow[0] != typed[0] or not (both or clear):
            return None
        return shadow if shadow[1] < typed[1] else typed

    def _keep_side_view(
        self, best: str, board: chess.Board, a_img: np.ndarray, conf: float
    ) -> None:
        """Keep the side view of the piece a confirmed move put down (a promotion's only
        when its type was clear: a wrong one kept draws the next ones to it)."""
        move = chess.Move.from_uci(best)
        piece = board.piece_at(move.from_square)
        kind = move.promotion or (piece.piece_type if piece else None)
        if kind not in PROMOTION_TYPES or board.is_castling(move):
            return
        if move.promotion and conf < SIDE_KEEP_CONF:
            return
        sil = self._side_view(board, move, a_img)
        if sil is not None:
            self._sides.add((board.turn, kind), sil, self._off_vertical(move.to_square))

    def _keep_height(self, best: str, board: chess.Board, a_img: np.ndarray) -> None:
        """Keep the tallest side view (its top, squares) a confirmed move (not a promotion,
        not a castling) showed of its piece's colour and type: how far its head may reach
        over the squares behind it (board_check.heads)."""
        assert self.maps is not None
        move = chess.Move.from_uci(best)
        piece = board.piece_at(move.from_square)
        if piece is None or move.promotion or board.is_castling(move):
            return
        # where the piece's former place lies behind its new head, the head did not change
        # there (the same colour before and after): its top would read too low
        z = np.array(silhouette.BILLBOARD_Z) >= sampling.BODY_SQUARES
        t = np.abs(np.array(silhouette.BILLBOARD_T)) <= silhouette.TOP_HALF
        head = silhouette.billboard_px(self.maps, move.to_square)[z][:, t].reshape(-1, 2)
        if sampling.hit(self.maps.columns[move.from_square], head).any():
            return
        sil = self._side_view(board, move, a_img)
        if sil is not None and sil.shows.any():
            key = (piece.color, piece.piece_type)
            self.heights[key] = max(self.heights.get(key, 0.0), sil.top)

    def _changed(
        self, b_img: np.ndarray, a_img: np.ndarray, maps: SquareMaps, board: chess.Board
    ) -> np.ndarray:
        """Pixels that changed between the images beyond noise and the frame's light change
        (computed where a square's reach is: nothing beside the board is a move). The light's
        change is not one factor: it is measured apart on the board and on each side's
        pieces (a board's wood may carry light baked into it that a lamp's flicker leaves,
        a lit top follows the lamp), and a pixel follows any factor between them."""
        assert self.look is not None
        r0, r1, c0, c1 = maps.box
        b = b_img[r0:r1, c0:c1].astype(np.float32)
        a = a_img[r0:r1, c0:c1].astype(np.float32)
        flat_a, flat_b = a.reshape(-1, a.shape[2]), b.reshape(-1, b.shape[2])
        step = max(1, len(flat_a) // 20000)
        # the light's change: the median ratio (most pixels did not change; a median of the
        # values themselves would jump between the light and dark squares' levels)
        gain = np.median((flat_a[::step] + 1.0) / (flat_b[::step] + 1.0), axis=0)
        gains = [gain, _board_gain(maps, b_img, a_img, board)]
        gains += self._side_gains(gain, maps, b_img, a_img, board)
        g_lo = np.min(gains, axis=0).astype(np.float32).reshape(1, 1, -1)
        g_hi = np.max(gains, axis=0).astype(np.float32).reshape(1, 1, -1)
        g = gain.astype(np.float32).reshape(1, 1, -1)
        self._gains = (g_lo, g_hi)
        d = np.maximum(
            np.maximum(a - np.minimum(b * g_hi, 255.0), np.minimum(b * g_lo, 255.0) - a), 0.0
        )
        # A saturated pixel does not follow the light: allow it the light's whole change.
        sat = (a >= 250.0) | (b >= 250.0)
        d = np.where(sat, np.maximum(d - 255.0 * np.abs(1.0 - g), 0.0), d)
        diff = (
            d[..., 0]
            if d.shape[2] == 1
            else np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2])
        )
        thr = self._change_thr()
        out = np.zeros(maps.shape, np.uint8)
        # an opening by a 2 x 2 square (OpenCV's MORPH_OPEN with an even kernel dilates with
        # the kernel unreflected: it would shift the mask a pixel)
        k = np.ones((2, 2), np.uint8)
        out[r0:r1, c0:c1] = cv2.dilate(
            cv2.erode((diff > thr).astype(np.uint8), k, anchor=(0, 0)), k, anchor=(1, 1)
        )
        return out

    def _side_gains(
        self,
        gain: np.ndarray,
        maps: SquareMaps,
        b_img: np.ndarray,
        a_img: np.ndarray,
        board: chess.Board,
    ) -> list[np.ndarray]:
        """Each side's pieces' light change: measured where it has enough pieces (and the
        exponent of it to the board's kept: piece = board ** exponent), from the kept
        exponent where it has not."""
        measured = _piece_gains(maps, b_img, a_img, board)
        out = []
        log_board = np.log(np.maximum(gain, 1e-3))
        for color in (chess.WHITE, chess.BLACK):
            if color in measured:
                out.append(measured[color])
                if np.all(np.abs(log_board) > 0.02):
                    exp = np.log(np.maximum(measured[color], 1e-3)) / log_board
                    seen = self._gain_exp.setdefault(color, [])
                    seen.append(np.clip(exp, 0.0, 3.0))
                    del seen[:-15]
            elif self._gain_exp.get(color):
                out.append(np.exp(log_board * np.median(self._gain_exp[color], axis=0)))
        return out

    def _change_thr(self) -> float:
        """Gray levels beyond the light's change from which a pixel changed."""
        assert self.look is not None
        return max(0.25 * min(self.look.contrast, self.look.least_gap), 4.0 * self.look.noise, 4.0)

    def _misfits(
        self, img: np.ndarray, board: chess.Board, uci: str, squares: Iterable[int]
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

    def _fits(
        self,
        img: np.ndarray,
        board: chess.Board,
        ch: dict[int, tuple[chess.Piece | None, chess.Piece | None]],
    ) -> float:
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
                votes = self._votes(img, s, occupied, low=True, shaded=True)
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

    def _votes(
        self,
        img: np.ndarray,
        square: int,
        occupied: set[int],
        low: bool = False,
        shaded: bool = False,
    ) -> np.ndarray | None:
        """Classes (look.CLASSES) of the square's base and axis samples that no nearer
        piece hides; None when too few are seen to tell (a piece's walls may look like the
        square behind it). `low`: to tell that it is empty: only the axis samples whose line
        of sight ends on the square itself when it is empty (higher ones then show what
        stands behind), and hidden wherever a nearer piece's column may reach. `shaded`: in
        gray, a sample of the square's own colour darkened as a shadow does (_shadow_floor to
        SHADE_TOP of it) counts as the square (a neighbour's shadow on a square a piece
        left, or on a piece's square), and (`low` too: is it empty?) on a light square a
        white-piece sample no paler than the empty light squares' palest (look.light_top)."""
        assert self.maps is not None
        axis = self.maps.axis_px[square][:LOW_AXIS] if low else self.maps.axis_px[square]
        pts = np.concatenate([self.maps.base_px[square], axis])
        hidden = lk.occluded(self.maps, occupied, square, pts, tall=low)
        if hidden.mean() > 1.0 - SEEN_FRAC:
            return None
        out: np.ndarray = self._classes(img, square, pts, low, shaded)[~hidden]
        return out

    def _classes(
        self, img: np.ndarray, square: int, pts: np.ndarray, low: bool, shaded: bool
    ) -> np.ndarray:
        """_votes' class of each of these points of `square`, hidden or not."""
        assert self.look is not None
        vals = sampling.sample(img, pts)
        cls = self.look.classify(np.full(len(pts), square), vals)
        light = float(self.look.centroids["light"][0]) * self.look.light_top * PALE_TOP
        if img.shape[2] == 1 and float(self.look.centroids["white"][0]) < light:
            # paler than any light square's sample: a white piece's top, though the learned
            # white (a median over its tops and shaded walls) lies below the light squares
            lit = vals[:, 0] / max(float(self.look.level[square][0]) * self.look.gain, 1.0)
            cls = np.where(lit > light, 2, cls)
        if shaded and img.shape[2] == 1:
            own = 0 if (chess.square_file(square) + chess.square_rank(square)) % 2 else 1
            ref = float(self.look.centroids[lk.CLASSES[own]][0])
            n = vals[:, 0] / max(float(self.look.level[square][0]) * self.look.gain, 1.0)
            floor = self._shadow_floor(square)
            cls = np.where((n >= floor * ref) & (n <= SHADE_TOP * ref), own, cls)
            if own == 0 and low:  # an empty light square's grain may be nearer a pale white
                cls = np.where((cls == 2) & (n <= self.look.light_top * ref), own, cls)
        out: np.ndarray = cls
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
        pale = np.linalg.norm(n, axis=1) > PALE * max(
            float(np.linalg.norm(cents["light"])), float(np.linalg.norm(cents["white"]))
        )
        white = int(np.sum((cls == 2) | ((cls == 4) & pale)))
        black = int(np.sum(cls == 3))
        return None if white == black == 0 else white >= black

    def _vote_color(self, img: np.ndarray, square: int, occupied: set[int]) -> bool:
        """The colour of a piece whose axis shows neither (a white body in its own shade
        looks like a dark square in gray): from the square's samples, white unless more show
        black; in gray a sample darkened as a shadow does counts as the square (a piece's
        shadow on its own base is no black piece). Paler samples are not counted white: a
        black piece's pale marker (the paper queen's disc) is pale too."""
        gray = img.shape[2] == 1
        votes = self._votes(img, square, occupied, shaded=gray)
        if votes is None:
            votes = self._votes(img, square, set(), shaded=gray)
        assert votes is not None
        return bool(np.sum(votes == 2) >= np.sum(votes == 3))

    def _looks_empty(self, img: np.ndarray, square: int, occupied: set[int]) -> bool:
        """Hardly any sample where a piece would stand shows other than the square's own
        colour (a piece's walls may be shaded like the other squares)."""
        votes = self._votes(img, square, occupied, low=True, shaded=True)
        return votes is None or _foreign(votes, square) < PIECE_FRAC

    def _shows_color(
        self, img: np.ndarray, square: int, color: bool, occupied: set[int], shaded: bool = False
    ) -> bool:
        """Enough samples show a piece, and no fewer of them the mover's colour than the
        other (a white piece's walls may show neither). `shaded`: the square may lie in a
        shadow (_votes)."""
        votes = self._votes(img, square, occupied, shaded=shaded)
        if votes is None:
            return True
        own, other = np.sum(votes == (2 if color else 3)), np.sum(votes == (3 if color else 2))
        share = _foreign(votes, square)
        if (
            color == chess.WHITE
            and img.shape[2] == 1
            and (chess.square_file(square) + chess.square_rank(square)) % 2 == 0
        ):
            # in gray, on a dark square a sample paler than the square is a white piece (its
            # walls in a lamp's shade may look black; nothing of a black piece is pale), at
            # full weight (a pawn's lit top may cover a fifth of the square)
            own += np.sum(votes == 4)
            share = float(np.mean(votes != 1))
        if color == chess.BLACK and img.shape[2] == 3:
            # in colour a black piece's walls are black too: neither the other square's
            # colour (a shadow) nor white's (the lit square) on the square is one (under a
            # low lamp a rook gone f3a3 left its shadow on b3, nearer the camera, seen as
            # the dark squares' colour, and f3b3 was confirmed)
            share = float(np.mean(votes == 3))
        return bool(share >= PIECE_FRAC and own >= max(other, 1))

    def _extra_changes(
        self,
        changed: np.ndarray,
        maps: SquareMaps,
        squares: list[int],
        b_img: np.ndarray,
        a_img: np.ndarray,
        board: chess.Board,
        uci: str,
        rivals: frozenset[int] = frozenset(),
    ) -> set[int]:
        """Squares under change blobs that the reaches of `squares` do not cover, but for a
        moved piece's shadow (in colour, a change that shows a square's hue before and after;
        then, and in gray, _shadow_like (a low lamp's shadow took the ambient light's tint),
        never on a square a rival candidate move fills that does not look empty: a rook gone
        to b2 in a lamp's dark corner changed it by a shadow's factor, while its top over b3
        made b8b3 the best)."""
        left = changed.copy()
        left[~maps.board_mask] = 0  # trays and the table: captured pieces go there
        left[maps.reach_mask(squares)] = 0
        if a_img.shape[2] == 3 and left.any():
            left[self._board_hued(b_img, left) & self._board_hued(a_img, left)] = 0
        n, labels, stats, _ = cv2.connectedComponentsWithStats(left, connectivity=8)
        area = float(np.median(maps.column_area())) / (1 + sampling.COLUMN_SQUARES)
        out: set[int] = set()
        self.last_extra = []
        after_board: chess.Board | None = None
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < EXTRA_FRAC * area:
                continue
            blob = labels == i
            counts = maps.column_sum(blob.astype(np.uint8))
            if after_board is None:
                after_board = board.copy(stack=False)
                after_board.push(chess.Move.from_uci(uci))
            if not self._rival_filled(
                a_img, int(np.argmax(counts)), rivals, after_board
            ) and self._shadow_like(blob, counts, b_img, a_img, squares, after_board):
                continue
            out.add(int(np.argmax(counts)))
            self.last_extra.append(blob)
        return out

    def _rival_filled(
        self, img: np.ndarray, square: int, rivals: frozenset[int], after_board: chess.Board
    ) -> bool:
        """Whether a rival candidate move fills this square and the image does not show it
        empty: only then is its change no shadow. A king's shadow leaving a neighbour square
        that a king move to it would fill is still a shadow while the square looks empty."""
        return square in rivals and not self._looks_empty(img, square, set(after_board.piece_map()))

    def _wrong_way(
        self, changed: np.ndarray, b_img: np.ndarray, a_img: np.ndarray, ch: Anatomy
    ) -> list[int]:
        """The squares a move changes whose foot changed one way (SHADOW_ONE_WAY of its
        changed pixels) against the way its piece coming or going changes it: a white piece
        leaving a dark square darkens it, a black one lightens any square, and the reverse
        as they arrive (a white piece on a light square may do either: not judged). Under a
        low lamp beside the a-file the c2 pawn's shadow left d2 and fell on d3 as it went
        c2c3, and d2d3 was confirmed: d2 had lightened."""
        assert self.maps is not None and self.look is not None
        out: list[int] = []
        for q, (before, after) in ch.items():
            piece = before if after is None else after
            if piece is None or (before is not None and after is not None):
                continue
            own = "light" if (chess.square_file(q) + chess.square_rank(q)) % 2 else "dark"
            step = float(
                np.linalg.norm(self.look.centroids["white" if piece.color else "black"])
                / max(float(np.linalg.norm(self.look.centroids[own])), 1e-6)
            )
            if abs(np.log(step)) < np.log(WAY_STEP):
                continue
            r0, c0, m = self.maps.feet[q]
            h, w = m.shape if m.size else (0, 0)
            sel = m & (changed[r0 : r0 + h, c0 : c0 + w] > 0) if m.size else m
            if not sel.any():
                continue
            way = self._one_way(
                b_img[r0 : r0 + h, c0 : c0 + w][sel], a_img[r0 : r0 + h, c0 : c0 + w][sel]
            )
            lighter = (step > 1.0) == (after is not None)  # how the piece changes it
            if way != 0 and (way > 0) != lighter:
                out.append(q)
        return out

    def _one_way(self, before: np.ndarray, after: np.ndarray) -> int:
        """+1 when these pixels (N x C) lightened nearly all (SHADOW_ONE_WAY), -1 when they
        darkened, 0 otherwise (beyond the frame's light change)."""
        b = before.astype(np.float64).mean(axis=1) + 1.0
        a = after.astype(np.float64).mean(axis=1) + 1.0
        thr = self._change_thr()
        lighter = int(np.sum(a > b * float(self._gains[1].mean()) + thr))
        darker = int(np.sum(a < b * float(self._gains[0].mean()) - thr))
        n = lighter + darker
        if n == 0:
            return 0
        return 1 if lighter >= SHADOW_ONE_WAY * n else (-1 if darker >= SHADOW_ONE_WAY * n else 0)

    def _shade_change(
        self, before: np.ndarray, after: np.ndarray, floor: float = SHADOW_RATIO
    ) -> bool:
        """Whether these pixels (N x C, before and after) changed as a shadow coming or
        going changes them: one way (darker, or lighter, nearly everywhere: a knocked
        piece's outline leaves one side and covers the other) by no more than a shadow's
        factor (SHADOW_RATIO: a piece gone or come shows a board square where a black
        piece stood)."""
        g_lo, g_hi = (float(g.mean()) for g in self._gains)
        b = before.astype(np.float64).mean(axis=1) + 1.0
        a = after.astype(np.float64).mean(axis=1) + 1.0
        thr = self._change_thr()
        darker = a < b * g_lo - thr
        lighter = a > b * g_hi + thr
        n = int(darker.sum() + lighter.sum())
        if n == 0 or max(darker.sum(), lighter.sum()) < SHADOW_ONE_WAY * n:
            return False
        ratio = (
            np.median(a[darker] / (b[darker] * g_lo))
            if darker.sum() > lighter.sum()
            else np.median(b[lighter] * g_hi / a[lighter])
        )
        return bool(ratio >= floor)

    def _shadow_floor(self, square: int) -> float:
        """The most a shadow may darken this square (a change blob mostly on it, or a sample
        taken for it): SHADOW_RATIO, or on a square PIECE_STEP times paler than a black piece
        less (a low lamp's shadow leaves a
        quarter of its light; a black piece come or gone on a light square changes it by
        black / light, a tenth or so)."""
        assert self.look is not None
        own = "light" if (chess.square_file(square) + chess.square_rank(square)) % 2 else "dark"
        cents = self.look.centroids
        step = float(np.linalg.norm(cents["black"]) / max(float(np.linalg.norm(cents[own])), 1e-6))
        return min(SHADOW_RATIO, PIECE_STEP * step)

    def _shade_moved(
        self, before: np.ndarray, after: np.ndarray, square: int, floor: float = SHADOW_RATIO
    ) -> bool:
        """Whether these pixels (mostly on `square`) changed as a shadow that moved with its
        piece: under a low lamp a piece's long shadow leaves part of a square and falls on
        the part beside it, one blob darker on one side and lighter on the other. Each side
        must have changed as a shadow does on its own (_shade_change), and be the square's
        own colour in a shadow where it is darker (after on one side, before on the other)
        and lit where it is lighter: a knocked white piece on a light square changes both
        ways by a shadow's factor too, but shows its own colour, paler than the square."""
        assert self.look is not None
        g_lo, g_hi = (float(g.mean()) for g in self._gains)
        b = before.astype(np.float64).mean(axis=1) + 1.0
        a = after.astype(np.float64).mean(axis=1) + 1.0
        thr = self._change_thr()
        darker, lighter = a < b * g_lo - thr, a > b * g_hi + thr
        n = int(darker.sum() + lighter.sum())
        if n == 0 or min(darker.sum(), lighter.sum()) < MOVED_SIDE * n:
            return False
        own = "light" if (chess.square_file(square) + chess.square_rank(square)) % 2 else "dark"
        lit = float(self.look.level[square].mean() * self.look.centroids[own].mean())
        lit *= self.look.gain
        shaded = max(np.median(a[darker]), np.median(b[lighter])) <= SHADE_TOP * lit
        if not shaded or abs(float(np.median(a[lighter])) / max(lit, 1.0) - 1.0) > LIT_TOL:
            return False
        return self._shade_change(before[darker], after[darker], floor) and self._shade_change(
            before[lighter], after[lighter], floor
        )

    def _shadowy(
        self, changed: np.ndarray, b_img: np.ndarray, a_img: np.ndarray, squares: set[int]
    ) -> set[int]:
        """Of these squares, those whose foot changed as a shadow changes it, in gray
        (_shade_change; none in colour, where a white piece's shade may keep the board's
        hue and a nearer piece hides most of a foot: a shadow is left to _extra_changes)."""
        assert self.maps is not None
        out: set[int] = set()
        if a_img.shape[2] != 1:
            return out
        for q in squares:
            r0, c0, m = self.maps.feet[q]
            if not m.size:
                continue
            h, w = m.shape
            sel = m & (changed[r0 : r0 + h, c0 : c0 + w] > 0)
            if sel.any() and self._shade_change(
                b_img[r0 : r0 + h, c0 : c0 + w][sel], a_img[r0 : r0 + h, c0 : c0 + w][sel]
            ):
                out.add(q)
        return out

    def _shadow_like(
        self,
        blob: np.ndarray,
        counts: np.ndarray,
        b_img: np.ndarray,
        a_img: np.ndarray,
        squares: list[int],
        after_board: chess.Board,
    ) -> bool:
        """Whether a change blob is a moved piece's shadow coming or going: near the move's
        squares (SHADOW_REACH), changed as a shadow changes pixels (_shade_change), and
        every piece under it still shows its colour (a white piece gone from a dark square
        darkens by a shadow's factor too)."""
        under = [int(q) for q in np.nonzero(counts)[0]]
        if any(
            min(chess.square_distance(q, m) for m in squares) > SHADOW_REACH
            for q in under
            if counts[q] >= 0.25 * counts.max()
        ):
            return False
        main = int(np.argmax(counts))
        floor = self._shadow_floor(main)
        if not self._shade_change(b_img[blob], a_img[blob], floor) and not self._shade_moved(
            b_img[blob], a_img[blob], main, floor
        ):
            return False
        occupied = set(after_board.piece_map())
        for q in under:
            piece = after_board.piece_at(q)
            if (
                piece is not None
                and counts[q] >= 0.25 * counts.max()
                and not self._shows_color(a_img, q, piece.color, occupied, shaded=True)
            ):
                return False
        return True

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

    def _refine(
        self, img: np.ndarray, board_after: chess.Board, move: chess.Move, emptied: list[int]
    ) -> None:
        """Keep what this image shows of the moved piece's shape, and measure the light on
        the squares the move emptied."""
        assert self.maps is not None and self.look is not None
        occupied = set(board_after.piece_map())
        for s in emptied:
            lk.relevel(self.look, self.maps, img, s, occupied)
        piece = board_after.piece_at(move.to_square)
        if piece is not None and not move.promotion:
            lk.add_shape(
                self.look,
                (piece.color, piece.piece_type),
                lk.shape_of(self.look, self.maps, img, move.to_square, piece.color),
            )
            lk.add_patch(
                self.look,
                (piece.color, piece.piece_type),
                lk.patch_of(self.look, self.maps, img, move.to_square, piece.color),
            )
            if self._by_view[piece.color]:
                self._views.add(
                    (piece.color, piece.piece_type),
                    radial_view.view_of(self.look, self.maps, img, move.to_square, piece.color),
                )

    @property
    def off_centre_measure(self) -> OffCentre | None:
        """What the learning image teaches of measuring offsets (None before learning).
        Chosen on first use, not while learning: trying the measures on the learning image
        takes longer than learning the look (0.5-0.9 s on a quiet machine), and no offset is
        asked for before the first move."""
        if self._off is None and self._off_from is not None:
            self._off = OffCentre.learn(*self._off_from)
            self._off_from = None
        return self._off

    def off_centre(
        self, image: np.ndarray, pieces: dict[int, chess.Piece]
    ) -> dict[int, tuple[float, float]]:
        """Square -> (dx, dy) metres (board frame) of each of `pieces` from its square's
        centre in this image, just read (its pose and light are the last detection's or
        read's)."""
        _, maps, look = self._ready()
        off = self.off_centre_measure
        assert off is not None
        return off.measure(look, maps, lk.channels(image), pieces)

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
            colors[s] = self._vote_color(img, s, occ) if color is None else color
        return board_read.plausible(self._type_costs(img, colors))

    def _type_costs(
        self, img: np.ndarray, colors: dict[int, bool]
    ) -> dict[int, tuple[bool, dict[int, float]]]:
        """Square -> (colour, type -> unlikeness of its patch to the type's learned ones)."""
        assert self.maps is not None and self.look is not None
        if self._bank is None or self._bank.stamp != board_read.PatchBank.stamp_of(self.look):
            self._bank = board_read.PatchBank.build(self.look, self._first_patches)
        if self._bank.by_shape:
            return {
                s: (
                    c,
                    dict(
                        lk.best_type(
                            self.look,
                            lk.shape_of(self.look, self.maps, img, s, c),
                            c,
                            board_read.TYPES,
                        )
                    ),
                )
                for s, c in colors.items()
            }
        out: dict[int, tuple[bool, dict[int, float]]] = {}
        for color in (True, False):
            squares = [s for s, c in colors.items() if c == color]
            if self._tops is not None and self._tops.color == color:
                costs = self._tops.costs(self.look, self.maps, img, squares)
            else:
                costs = self._bank.costs(
                    [lk.patch_of(self.look, self.maps, img, s, color) for s in squares], color
                )
            out.update(zip(squares, ((color, c) for c in costs), strict=True))
        return out


PALE = 1.05
RIVAL_SHARE = 0.4
"""A candidate move scored above this share of the best one's is its rival (the squares it
fills are no shadow's)."""
PALE_TOP = 1.1
"""In gray a sample this much paler than the palest empty light square's (look.light_top)
is a white piece's lit top, whatever the learned white (a median over tops and shaded walls
may lie below the light squares)."""
"""An axis sample this much paler than the light squares and the learned white is a white
piece's lit top."""
WALL_WEIGHT = 0.2
"""Weight of a sample that shows the other square colour (a piece's wall, or a shadow on an
empty square) beside one that shows a piece's colour."""


def _ranked_type(
    best: str, ranked: Sequence[tuple[int, float]], lone_d2: float
) -> tuple[str, float, float, str | None]:
    """The promotion `best` as the nearest of `ranked` ((type, distance), nearest first): its
    confidence (the gap to the next type over that type's distance), margin and runner-up; a
    lone type is measured against `lone_d2`."""
    t, d1 = ranked[0]
    d2 = ranked[1][1] if len(ranked) > 1 else lone_d2
    runner = best[:4] + chess.piece_symbol(ranked[1][0]) if len(ranked) > 1 else None
    conf = float(np.clip((d2 - d1) / max(d2, 1e-9), 0.0, 1.0))
    return best[:4] + chess.piece_symbol(t), conf, d2 - d1, runner


def _bounded(
    typed: tuple[str, float, float, str | None], conf: float, margin: float, runner: str | None
) -> tuple[str, float, float, str | None]:
    """The typed promotion, its confidence, margin and runner-up bounding the move's."""
    uci, type_conf, type_margin, other = typed
    if type_conf < conf:
        return uci, type_conf, type_margin, other
    return uci, conf, margin, runner


def _unclear_promotion(
    best: str, runner: str | None, conf: float, margin: float, by: str, floor: float
) -> MoveResult:
    """The refusal of a promotion whose type `by` (the patch, the side view) does not make
    clear."""
    return _type_refused(
        best,
        runner,
        conf,
        margin,
        f"{best} or {runner}: the promoted piece's type is unclear from its {by} (confidence "
        f"{conf:.2f}, below {floor})",
    )


def _type_refused(
    best: str, runner: str | None, conf: float, margin: float, reason: str
) -> MoveResult:
    """A promotion refused for its type: a desync naming its square, with the type's
    confidence and margin."""
    return MoveResult(None, conf, runner, 0.0, (best[2:4],), reason, {}, margin)


def _unsided_refusal(best: str, runner: str | None, conf: float, margin: float) -> MoveResult:
    """The refusal of an oblique promotion before the game has shown a side view of the
    mover's colour, on a cell whose start pieces' patches do not tell their types apart
    (PROMOTION_MIN_CONF_UNSURE): there the patch is all that is left, and it is not enough
    (seed 20261299's oblique Staunton cells: a7b8q typed a rook at 0.66, a2b1b at 0.51)."""
    return _type_refused(
        best,
        runner,
        conf,
        margin,
        f"{best[:4]}: the promoted piece's type is unclear: no side view of that colour is "
        "kept yet, and the start position's patches do not tell its types apart",
    )


def _lone_under_promotion(kind: int, kept: int) -> str | None:
    """The type's name where a promotion is typed a rook, bishop or knight from a single
    kept exemplar (patch or radial view) of the colour's (a --start-fen with one of each):
    one cannot be told from its twins' (from such positions 16 of 96 hand promotions were
    typed wrong, at 0.28-0.64, all among rooks, bishops and knights); None otherwise (the
    start position shows two of each, and a game adds more)."""
    return chess.piece_name(kind) if kind != chess.QUEEN and kept <= 1 else None


def _lone_exemplar_refusal(
    typed: tuple[str, float, float, str | None], kind: str, by: str
) -> MoveResult:
    """The refusal of an under-promotion typed from a single learned exemplar of its type."""
    best, conf, margin, runner = typed
    return _type_refused(
        best,
        runner,
        conf,
        margin,
        f"{best} or {runner}: the promoted piece's type is unclear from its {by}: vision "
        f"learned one {kind} of that colour only (confidence {conf:.2f})",
    )


def _gray_u8(image: np.ndarray) -> np.ndarray:
    """uint8 gray of a gray or RGB frame (what following the corners needs)."""
    out: np.ndarray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    return out


def _piece_gains(
    maps: SquareMaps, b_img: np.ndarray, a_img: np.ndarray, board: chess.Board
) -> dict[bool, np.ndarray]:
    """Per side with PIECE_GAIN_SQUARES pieces or more, the median over its pieces of the
    median after / before ratio up their axes (per channel; most pieces did not move)."""
    out = {}
    for color in (chess.WHITE, chess.BLACK):
        sqs = [s for s, p in board.piece_map().items() if p.color == color]
        if len(sqs) < PIECE_GAIN_SQUARES:
            continue
        out[color] = _median_ratio(b_img, a_img, maps.axis_px[sqs])
    return out


def _median_ratio(b_img: np.ndarray, a_img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Per channel, the median over squares of the median after / before ratio of their
    sample points (`pts`: squares x points x 2)."""
    bv = sampling.sample(b_img, pts).astype(np.float64)
    av = sampling.sample(a_img, pts).astype(np.float64)
    out: np.ndarray = np.median(np.median((av + 1.0) / (bv + 1.0), axis=1), axis=0)
    return out


def _board_gain(
    maps: SquareMaps, b_img: np.ndarray, a_img: np.ndarray, board: chess.Board
) -> np.ndarray:
    """The empty squares' light change: the median over them of the median after / before
    ratio of their base samples (per channel). The whole box's median may follow the pieces
    and what lies around the board instead: on seed 20261227's first random cell, under two
    lamps, a frame's flicker changed the box by 8 % and left the board as it was, and every
    light square was taken for a change."""
    sqs = [s for s in chess.SQUARES if board.piece_at(s) is None]
    return _median_ratio(b_img, a_img, maps.base_px[sqs])


PIECE_GAIN_SQUARES = 4
"""Pieces of a side from which its light change is measured on them (fewer: one moved piece
would sway the median; the exponent learned on earlier frames is used)."""


def _foreign(votes: np.ndarray, square: int) -> float:
    """Share of a square's samples that show a piece: of a piece's colour, or (weighed less,
    a shadow looks the same) of the other square colour."""
    del square
    return float(np.mean((votes == 2) | (votes == 3)) + WALL_WEIGHT * np.mean(votes == 4))


def _start_range(color: bool, measure: Callable[[int], float]) -> tuple[float, float]:
    """The least and the most of `measure` over the squares of `color`'s start ranks (where
    its patches and views were learned)."""
    ranks = (0, 1) if color == chess.WHITE else (6, 7)
    values = [measure(chess.square(f, r)) for f in range(8) for r in ranks]
    return min(values), max(values)


def _hidden_refusal(
    best: str, hidden: str, anatomy: dict[str, Anatomy], scores: dict[str, float]
) -> MoveResult:
    """The desync reply when `best` explains `hidden` only as hidden behind it
    (LearnedVision._hidden_rival)."""
    return MoveResult(
        None,
        0.0,
        hidden,
        0.0,
        tuple(_names(set(anatomy[best]) | set(anatomy[hidden]))),
        f"{best} or {hidden}: {best}'s squares hide {hidden}'s, which changed more "
        "(the images do not tell them apart)",
        scores,
    )


def _rival_squares(
    best: str, others: list[str], scores: dict[str, float], anatomy: dict[str, Anatomy]
) -> frozenset[int]:
    """The squares that candidate moves other than `best` (scored above RIVAL_SHARE of it)
    fill and `best` does not change."""
    mine = set(anatomy[best])
    out = {
        s
        for u in others
        if scores[u] > max(RIVAL_SHARE * scores[best], 0.0)
        for s, (_, after) in anatomy[u].items()
        if after is not None and s not in mine
    }
    return frozenset(out)


def _changed_squares(
    board: chess.Board, move: chess.Move
) -> dict[int, tuple[chess.Piece | None, chess.Piece | None]]:
    """Square -> (piece before, piece after) for every square the move changes (from the
    move's own rules, without playing it: this runs for every legal move of every ply)."""
    piece = board.piece_at(move.from_square)
    assert piece is not None
    arrives = chess.Piece(move.promotion, piece.color) if move.promotion else piece
    out: dict[int, tuple[chess.Piece | None, chess.Piece | None]] = {
        move.from_square: (piece, None)
    }
    if board.is_castling(move):
        rank = chess.square_rank(move.from_square)
        king_side = chess.square_file(move.to_square) > chess.square_file(move.from_square)
        rook_from = chess.square(7 if king_side else 0, rank)
        rook_to = chess.square(5 if king_side else 3, rank)
        king_to = chess.square(6 if king_side else 2, rank)
        rook = board.piece_at(rook_from)
        out.pop(move.from_square)
        out.update(
            {
                move.from_square: (piece, None),
                rook_from: (rook, None),
                king_to: (None, piece),
                rook_to: (None, rook),
            }
        )
        return out
    out[move.to_square] = (board.piece_at(move.to_square), arrives)
    if board.is_en_passant(move):
        victim = chess.square(
            chess.square_file(move.to_square), chess.square_rank(move.from_square)
        )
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
