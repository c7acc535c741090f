"""The learned vision's promotions and start-position learning on the Staunton overhead cell
(tests/data/staunton_overhead.toml: turned boxwood and ebony pieces under a key light, in gray)
and the paper cell, rendered by the sim's real World: a promotion is read right or refused as
a desync naming its square, never confirmed with a wrong type."""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path

import chess
import cv2
import numpy as np
import pytest

from services.common import cell as cellfile
from services.vision import cast_shadow, radial_view
from services.vision.learned import (
    PROMOTION_MIN_CONF,
    PROMOTION_MIN_CONF_FEW,
    PROMOTION_MIN_CONF_FEW_APART,
    PROMOTION_MIN_CONF_UNSURE,
    SHADOW_AGREE_CONF,
    VIEW_FEW,
    VIEW_MIN_CONF,
    VIEW_MIN_CONF_FEW,
    LearnedVision,
    MoveResult,
)
from services.vision.look import PROMOTION_TYPES, channels
from tests.vision_cellfiles import (
    ROOT,
    SHIPPED,
    STAUNTON,
    cell_world,
    intrinsics,
    learned_at_start,
    random_cells,
)
from tests.vision_scenes import Scene

PAPER = ROOT / "deploy" / "cells" / "paper.toml"
SEED = 2
FILES = "bg"


def _learned_at_start(cell: cellfile.Cell, seed: int) -> tuple[LearnedVision, np.ndarray]:
    """A vision learned from the cell's start image (pieces nudged up to 8 mm, turned), and
    that image."""
    world = cell_world(cell, seed)
    try:
        Scene(world, random.Random(seed), 0.008).reset(chess.STARTING_FEN)
        image = world.render()
    finally:
        world.close()
    vision = LearnedVision(intrinsics(cell))
    vision.learn(image, chess.STARTING_FEN)
    return vision, image


def _promotions(path: Path) -> Iterator[tuple[chess.Move, MoveResult]]:
    """Every promotion piece pushed to the last rank on FILES, both colours (two kings
    beside it), read by a vision learned from the start position of the same World."""
    cell = cellfile.load_cell(path)
    with learned_at_start(cell, SEED, 0.008) as (world, scene, vision):
        for f in FILES:
            for white in (True, False):
                fr, to = (f + "7", f + "8") if white else (f + "2", f + "1")
                board = chess.Board(None)
                board.set_piece_at(chess.H5, chess.Piece(chess.KING, chess.WHITE))
                board.set_piece_at(chess.A4, chess.Piece(chess.KING, chess.BLACK))
                board.set_piece_at(chess.parse_square(fr), chess.Piece(chess.PAWN, white))
                board.turn = white
                for t in PROMOTION_TYPES:
                    move = chess.Move.from_uci(fr + to + chess.piece_symbol(t))
                    scene.reset(board.fen())
                    before = world.render()
                    scene.play(board, move)
                    yield move, vision.detect_move(board.fen(), before, world.render())


@pytest.fixture(scope="module")
def staunton_reads() -> list[tuple[chess.Move, MoveResult]]:
    """The 16 promotions of _promotions on the Staunton cell, read once for the tests below."""
    return list(_promotions(STAUNTON))


def test_no_promotion_is_confirmed_with_a_wrong_type_on_the_staunton_cell(
    staunton_reads: list[tuple[chess.Move, MoveResult]],
) -> None:
    """Each promotion piece on a promotion square, both colours: the type read is the type
    played, or the move is refused as a desync naming the promotion square, its confidence
    below what the learned cell confirms and a margin to the runner-up type. (The start
    pieces stand on the far side from where their colour promotes, under another light:
    before, 13 of these 16 were confirmed with a wrong type.)"""
    refused = 0
    for move, r in staunton_reads:
        assert 0.0 <= r.confidence <= 1.0
        if r.move_uci is None:
            refused += 1
            assert r.desync_squares == (chess.square_name(move.to_square),), r.reason
            assert "type is unclear" in r.reason
            assert r.runner_up_uci is not None and r.runner_up_uci[:4] == move.uci()[:4]
        else:
            assert r.move_uci == move.uci(), f"{move.uci()} read {r.move_uci} ({r.confidence:.2f})"
    assert refused > 0  # the refusal is what these images make it do


def test_black_promotions_on_the_staunton_cell_are_read_by_their_radial_view(
    staunton_reads: list[tuple[chess.Move, MoveResult]],
) -> None:
    """Ebony shows outlined on both square colours, so black's promoted pieces are typed by
    their view along the line from the camera's foot: right after learning (the start
    position's views only: the higher floor, VIEW_MIN_CONF_FEW), at least 3 of black's 8 read
    right (before the radial view 2 of the 16; at a floor of 0.25, 5, where the bench's images
    read wrong types too), none wrong."""
    right = [m.uci() for m, r in staunton_reads if r.move_uci == m.uci()]
    assert all(r.move_uci in (None, m.uci()) for m, r in staunton_reads)
    assert sum(u[1] == "2" for u in right) >= 3, right


def test_a_promotion_whose_radial_view_is_unclear_is_refused() -> None:
    """Where two types' kept views are alike (here the knight's views kept for the bishop
    too) the radial view's type confidence is below the floor: the promotion is refused as a
    desync naming its square, never confirmed as either type; the floor is VIEW_MIN_CONF_FEW
    while a type has fewer than VIEW_FEW views (right after learning), VIEW_MIN_CONF once
    every type has that many."""
    cell = cellfile.load_cell(STAUNTON)
    with learned_at_start(cell, SEED) as (world, scene, vision):
        assert vision._by_view == {chess.WHITE: False, chess.BLACK: True}
        kept = vision._views.kept
        kept[(chess.BLACK, chess.BISHOP)] = list(kept[(chess.BLACK, chess.KNIGHT)])
        board = chess.Board("8/8/8/7K/k7/8/6p1/8 b - - 0 1")
        move = chess.Move.from_uci("g2g1n")
        scene.reset(board.fen())
        before = world.render()
        scene.play(board, move)
        after = world.render()
        first = vision.detect_move(board.fen(), before, after)
        for key in [k for k in kept if not k[0]]:
            kept[key] = (kept[key] * VIEW_FEW)[:VIEW_FEW]
        taught = vision.detect_move(board.fen(), before, after)
    for r, floor in ((first, VIEW_MIN_CONF_FEW), (taught, VIEW_MIN_CONF)):
        assert r.move_uci is None, r
        assert r.desync_squares == ("g1",)
        assert "radial view" in r.reason and f"below {floor})" in r.reason, r.reason
        assert r.confidence < floor


def test_promotions_on_the_paper_cell_are_confirmed() -> None:
    """Where the start pieces tell the types apart wherever they stand (the paper's shapes
    under the headlight), the floor is low: of each promotion piece on a promotion square,
    both colours, at least three in four are read and confirmed, none with a wrong type (on
    the Staunton cell's floor most would be refused)."""
    results = list(_promotions(PAPER))
    for move, r in results:
        assert r.move_uci in (None, move.uci()), f"{move.uci()} read {r.move_uci}"
    assert sum(r.move_uci is not None for _, r in results) >= 0.75 * len(results)


@pytest.mark.parametrize(
    ("path", "outlined", "by_view"),
    [
        (STAUNTON, {True: False, False: True}, {True: False, False: True}),
        (PAPER, {True: True, False: True}, {True: False, False: False}),
    ],
)
def test_the_radial_view_types_a_colour_only_where_it_shows_outlined_and_the_patch_fails(
    path: Path, outlined: dict[bool, bool], by_view: dict[bool, bool]
) -> None:
    """Learned from the start image: boxwood beside maple in gray is not outlined (its view
    is the light's), ebony is; the paper's two colours both are, but its start pieces'
    patches tell the types apart, so its promotions keep the patch and its floor of 0.1."""
    cell = cellfile.load_cell(path)
    vision, _ = _learned_at_start(cell, SEED)
    assert vision.look is not None
    assert radial_view.outlined(vision.look) == outlined
    assert vision._by_view == by_view


@pytest.mark.parametrize("seed", [5, 22, 27])
def test_the_staunton_start_is_learned_with_white_pieces_in_their_own_shade(seed: int) -> None:
    """Start images whose white g1 knight, a1 rook or f2 pawn stands so that its axis shows
    its shaded wall (the dark square's shade in gray) and its shadow falls on its square:
    learned, not refused as showing a black piece there (before, each of these was)."""
    cell = cellfile.load_cell(STAUNTON)
    vision, image = _learned_at_start(cell, seed)
    seen = vision.read_board(image)
    want = chess.Board().piece_map()
    assert {s: p.color for s, p in seen.items()} == {s: p.color for s, p in want.items()}


KING_STEPS = [
    ("1k3b2/8/8/1p2ppp1/8/4K3/8/8 w - - 6 52", "e3e2"),
    ("1k6/8/7b/1p2ppp1/8/8/3K4/8 w - - 10 54", "d2d1"),
    ("8/2k5/7b/1p2ppp1/8/8/8/3K4 w - - 12 55", "d1e1"),
    ("5b2/8/1k6/1p2ppp1/8/8/5K2/8 w - - 16 57", "f2e2"),
    ("5b2/1k2p1p1/1p6/5p2/1K6/8/8/8 w - - 5 43", "b4a4"),
]


def test_a_kings_step_is_read_though_its_shadow_leaves_a_square_another_step_would_fill() -> None:
    """Under the Staunton cell's key light a king's shadow lies on a neighbour square; when
    the king steps away, that square changes by a shadow's factor. Another king step would
    fill it, so such a change must not be excused as a shadow where the square shows a
    piece: but where it still looks empty it is the shadow. (Before, all five were refused
    with "changes at <the shadow's square> that <move> does not explain".)"""
    cell = cellfile.load_cell(STAUNTON)
    with learned_at_start(cell, SEED) as (world, scene, vision):
        read = []
        for fen, uci in KING_STEPS:
            board = chess.Board(fen)
            scene.reset(fen)
            before = world.render()
            scene.play(board, chess.Move.from_uci(uci))
            r = vision.detect_move(fen, before, world.render())
            read.append((uci, r.move_uci, r.reason))
    assert all(got == uci for uci, got, _ in read), read


FIXTURES = Path(__file__).resolve().parent / "data" / "vision"
FEW_FEN = "8/5P2/8/4K3/8/1B6/7k/8 w - - 0 1"
"""A white bishop promotion on f8 of `bench_vision.py --cell-file
tests/data/staunton_overhead.toml --plies 216 --per-kind 1 --seed 6` (no random plies: read
right after learning); its images, as the bench rendered them, are in
tests/data/vision/staunton_promotion_*.png."""


def _image(name: str) -> np.ndarray:
    image = cv2.imread(str(FIXTURES / name), cv2.IMREAD_UNCHANGED)
    assert image is not None, f"tests/data/vision/{name} is missing"
    return np.asarray(image)


def _fixture_read(cell: Path | cellfile.Cell, prefix: str, fen: str) -> MoveResult:
    """The ply of fixtures `prefix`_before and _after read by a vision learned from
    `prefix`_first, the images of `bench_vision.py` on that cell (or cell file)."""
    first, before, after = (_image(f"{prefix}_{n}.png") for n in ("first", "before", "after"))
    vision = LearnedVision(
        intrinsics(cell if isinstance(cell, cellfile.Cell) else cellfile.load_cell(cell))
    )
    vision.learn(first, chess.STARTING_FEN)
    return vision.detect_move(fen, before, after)


def _assert_refused_below(r: MoveResult, square: str, floor: float, trap: float) -> None:
    """The promotion was refused naming `square`, below the patch floor `floor`, at a type
    confidence from `trap` (the floor it would have passed: the trap is set)."""
    assert r.move_uci is None, f"confirmed {r.move_uci}"
    assert r.desync_squares == (square,)
    assert f"below {floor})" in r.reason, r.reason
    assert trap <= r.confidence < floor


def test_right_after_learning_a_white_promotion_takes_the_higher_patch_floor() -> None:
    """Boxwood is typed by its patch; with only the start position's patches, f7f8b comes out
    a rook at a confidence above the Staunton cell's floor of 0.4 (confirmed, a wrong move):
    while a type has fewer than VIEW_FEW patches the floor is PROMOTION_MIN_CONF_FEW, and the
    move is refused naming f8. Its cast shadow names the rook too, but at 0.2, below
    SHADOW_AGREE_CONF (at 0.42 where a shadow's end at the frame's edge, beyond which it
    falls on the table, was taken for the piece's)."""
    r = _fixture_read(STAUNTON, "staunton_promotion", FEW_FEN)
    _assert_refused_below(r, "f8", PROMOTION_MIN_CONF_FEW, PROMOTION_MIN_CONF_UNSURE)


PAPER_FEW_FEN = "1r6/1KP1k3/8/8/B7/8/8/8 w - - 0 1"
"""A white bishop promotion capturing on b8 of `bench_vision.py --cell-file
deploy/cells/paper.toml --plies 200 --per-kind 4` (no random plies: read right after
learning); its images, as the bench rendered them, are in
tests/data/vision/paper_promotion_*.png."""


def test_right_after_learning_the_paper_cell_types_a_promotion_only_when_clear() -> None:
    """The paper cell's start pieces are told apart, so its floor is PROMOTION_MIN_CONF; but
    with only the start position's patches, 84 of its 704 promotions came out another type,
    up to 0.28, and c7b8b was confirmed as a knight at 0.15 (when that floor was 0.1). While
    the read type or the runner-up has fewer than VIEW_FEW patches the floor is
    PROMOTION_MIN_CONF_FEW_APART, and the move is refused naming b8, below that floor."""
    r = _fixture_read(PAPER, "paper_promotion", PAPER_FEW_FEN)
    _assert_refused_below(r, "b8", PROMOTION_MIN_CONF_FEW_APART, 0.1)
    assert PROMOTION_MIN_CONF < PROMOTION_MIN_CONF_FEW_APART


DARK_UNDER_LAMP = random_cells(6, 20261228, tuple(cellfile.load_cell(p) for p in SHIPPED))[4]
"""`bench_vision.py --cell-file shipped --randomize 6 --seed 20261228`'s fifth cell: a dark
board in a dark frame about the paper cell, under a lamp whose shadows are as dark as its
black pieces. tests/data/vision/dark_lamp_first.png is the bench's learning image;
dark_lamp_before and _after show DARK_FEN's h2h1q."""
DARK_FEN = "8/8/4K3/8/8/5k2/7p/8 b - - 0 1"


def test_promotions_of_a_colour_not_told_apart_are_typed_only_when_clear() -> None:
    """In the learning image 5 of white's 6 start rooks, bishops and knights are typed right
    with their own exemplars left out and 2 of black's: both together passed TOLD_APART, and
    after 190 plies the bench confirmed b2a1n as b2a1r at 0.23. Black's promotions are typed
    as on a cell not told apart: right after learning the floor is PROMOTION_MIN_CONF_FEW,
    and h2h1q, read at a confidence the told-apart floor passes, is refused naming h1."""
    r = _fixture_read(DARK_UNDER_LAMP, "dark_lamp", DARK_FEN)
    _assert_refused_below(r, "h1", PROMOTION_MIN_CONF_FEW, PROMOTION_MIN_CONF_FEW_APART)


FAR_LAMP = random_cells(6, 20261230, tuple(cellfile.load_cell(p) for p in SHIPPED))[4]
"""`bench_vision.py --cell-file shipped --randomize 6 --seed 20261230`'s fifth cell: about the
paper cell, its camera nearly above, under a single lamp 0.41 m high beside white's side: the
eighth rank is twice as far from its foot as the first. tests/data/vision/far_lamp_first.png
is the bench's learning image; far_lamp_before and _after show FAR_FEN's a7a8r."""
FAR_FEN = "8/P7/8/Q2KB1k1/N7/1n6/5R2/8 w - - 0 1"


def test_a_promotion_lit_unlike_its_start_pieces_is_typed_only_when_clear() -> None:
    """White's start pieces are told apart here (6 of 6), but on the eighth rank the bench
    typed white's promotions wrong as often as right, up to 0.46, and confirmed 12 as rooks.
    Where a promotion square lies more than LIT_APART farther from the lamp's foot than the
    mover's start squares the patch is trusted only from PROMOTION_MIN_CONF_FEW: a7a8r, read
    as a queen at a confidence the told-apart floor passes, is refused naming a8."""
    r = _fixture_read(FAR_LAMP, "far_lamp", FAR_FEN)
    assert r.reason.startswith("a7a8q or a7a8r"), r.reason
    _assert_refused_below(r, "a8", PROMOTION_MIN_CONF_FEW, PROMOTION_MIN_CONF_FEW_APART)


LEANING_VIEW = random_cells(8, 20261231, tuple(cellfile.load_cell(p) for p in SHIPPED))[4]
"""`bench_vision.py --cell-file shipped --randomize 8 --seed 20261231`'s fifth cell: about the
paper cell, its camera 0.19 m towards white's side, so it sees white's start ranks nearly
from above and the eighth rank 17 degrees off vertical; its start pieces are not told apart,
so promotions are typed by their radial view. tests/data/vision/leaning_view_first.png is
the bench's learning image; leaning_view_before and _after show LEANING_FEN's b7b8n."""
LEANING_FEN = "8/1P2K3/8/8/8/8/7k/8 w - - 0 1"


def test_a_promotion_leaning_unlike_its_start_views_is_typed_only_when_clear() -> None:
    """White's radial views were learned on ranks 1 and 2: the bench confirmed 19 of white's
    bishop and knight promotions on the eighth rank as rooks, at 0.16-0.31. The radial view
    is trusted there, as the patch is, only from PROMOTION_MIN_CONF_UNSURE: with every type's
    views kept VIEW_FEW times, b7b8n is read as a rook above VIEW_MIN_CONF and refused naming
    b8."""
    first, before, after = (_image(f"leaning_view_{n}.png") for n in ("first", "before", "after"))
    vision = LearnedVision(intrinsics(LEANING_VIEW))
    vision.learn(first, chess.STARTING_FEN)
    assert vision._by_view[chess.WHITE]
    kept = vision._views.kept
    for key in [k for k in kept if k[0]]:
        kept[key] = (kept[key] * VIEW_FEW)[:VIEW_FEW]
    r = vision.detect_move(LEANING_FEN, before, after)
    assert r.reason.startswith("b7b8r or"), r.reason
    assert "radial view" in r.reason
    _assert_refused_below(r, "b8", PROMOTION_MIN_CONF_UNSURE, VIEW_MIN_CONF)


SHADOW_FEN = "3r4/k1P5/8/4K3/8/8/8/8 w - - 0 1"
"""A white rook promotion capturing on d8, of the same bench's images as FEW_FEN (seed 6,
right after learning), in tests/data/vision/staunton_shadow_*.png."""


def test_a_white_promotion_the_patch_leaves_unclear_is_typed_where_its_shadow_agrees() -> None:
    """Right after learning the patch reads c7d8r a rook at 0.32, below the floor of 0.5
    (refused before); under the key light its cast shadow, against black's start back rank
    where white promotes, names the rook too at more than SHADOW_AGREE_CONF: confirmed, at
    the lesser of the two confidences."""
    cell = cellfile.load_cell(STAUNTON)
    vision = LearnedVision(intrinsics(cell))
    vision.learn(_image("staunton_promotion_first.png"), chess.STARTING_FEN)
    before, after = (_image(f"staunton_shadow_{n}.png") for n in ("before", "after"))
    r = vision.detect_move(SHADOW_FEN, before, after)
    assert r.move_uci == "c7d8r", r.reason
    assert SHADOW_AGREE_CONF <= r.confidence < PROMOTION_MIN_CONF_FEW


def test_a_cell_whose_pale_pawns_cast_no_shadow_learns_no_lamp() -> None:
    """The paper cell's headlight casts no shadows: its white pawns show no dark region
    beyond them, so no lamp is learned and no promotion is typed by a shadow (its black
    pieces, dark themselves, would pass for shadows)."""
    vision, image = _learned_at_start(cellfile.load_cell(PAPER), 1)
    assert vision.look is not None and vision.maps is not None
    board = chess.Board()
    assert cast_shadow.learn(vision.look, vision.maps, channels(image), board) is None
    staunton, first = _learned_at_start(cellfile.load_cell(STAUNTON), 1)
    assert staunton.look is not None and staunton.maps is not None
    assert cast_shadow.learn(staunton.look, staunton.maps, channels(first), board) is not None


def test_back_rank_shadows_that_reach_a_neighbour_are_no_exemplars() -> None:
    """Under a low lamp beside the a-file (`bench_vision.py --cell-file deploy/cells/paper.toml
    --randomize 4 --seed 90417`, its second cell) each of white's back-rank pieces casts its
    shadow along the rank onto its neighbour: as exemplars they had a black knight promotion,
    c2b1n, confirmed as a rook. A start shadow that reaches another piece is no exemplar, so
    rank 1 keeps none; black's rank 8, whose queen's side shadows fall clear, keeps one of
    every type."""
    cell = random_cells(4, 90417, (cellfile.load_cell(PAPER),))[1]
    vision, image = _learned_at_start(cell, 90417)
    assert vision.look is not None and vision.maps is not None
    board, img = chess.Board(), channels(image)
    shadows = cast_shadow.learn(vision.look, vision.maps, img, board)
    assert shadows is not None and sorted(shadows.refs) == [7]
    rank1 = [q for q in chess.SQUARES if chess.square_rank(q) == 0]
    seen = [cast_shadow.measure(vision.look, vision.maps, img, q, shadows.foot) for q in rank1]
    assert all(m is not None for m in seen)  # the trap: every one casts a shadow


@pytest.mark.parametrize(("path", "by"), [(PAPER, "radial view"), (STAUNTON, "patch")])
def test_an_under_promotion_typed_from_one_learned_piece_of_its_type_is_refused(
    path: Path, by: str
) -> None:
    """Learned from a --start-fen with one white rook, bishop and knight, the one patch or
    radial view of each cannot be told from its twins' (from such positions 16 of 96 hand
    promotions were typed wrong, up to 0.64): a rook, bishop or knight promotion is refused
    naming the lone piece (one typed a queen falls below the floor); a queen's is still read on
    the paper cell."""
    fen = "1k6/4P3/8/8/8/8/8/RNBQK3 w - - 0 1"
    cell = cellfile.load_cell(path)
    world = cell_world(cell, 0)
    try:
        scene = Scene(world, random.Random(0))
        scene.reset(fen)
        vision = LearnedVision(intrinsics(cell))
        vision.learn(world.render(), fen)
        reads = {}
        for uci in ("e7e8r", "e7e8b", "e7e8n", "e7e8q"):
            scene.reset(fen)
            before = world.render()
            scene.play(chess.Board(fen), chess.Move.from_uci(uci))
            reads[uci] = vision.detect_move(fen, before, world.render())
    finally:
        world.close()
    lone = 0
    for uci in ("e7e8r", "e7e8b", "e7e8n"):
        r = reads[uci]
        assert r.move_uci is None and r.desync_squares == ("e8",), (uci, r)
        if r.reason[4] != "q":  # typed a rook, bishop or knight (else its floor refused it)
            assert f"unclear from its {by}: vision learned one " in r.reason, (uci, r.reason)
            lone += 1
    assert lone >= 2
    if path == PAPER:
        assert reads["e7e8q"].move_uci == "e7e8q", reads["e7e8q"].reason


UNSIDED_SEED = 20261299
"""bench_vision's --randomize 4 seed whose two oblique Staunton cells each confirmed a wrong
promotion from its patch before any side view was kept (a7b8q as a rook at 0.66, a2b1b at
0.51)."""


@pytest.mark.parametrize(
    ("index", "fen", "uci"),
    [
        (1, "1r6/P7/8/1B6/6K1/8/2k5/8 w - - 0 1", "a7b8q"),
        (3, "8/7K/8/8/6b1/2k5/p5r1/1R6 b - - 0 1", "a2b1b"),
    ],
)
def test_an_oblique_promotion_before_any_side_view_is_refused_where_patches_do_not_tell(
    index: int, fen: str, uci: str
) -> None:
    """Obliquely the side view types a promotion; before the game has shown one of the
    mover's colour only the patch is left, and on a cell whose start pieces' patches are not
    told apart it is not enough: the promotion is refused naming its square, never typed."""
    cell = random_cells(4, UNSIDED_SEED, tuple(cellfile.load_cell(p) for p in SHIPPED))[index]
    with learned_at_start(cell, UNSIDED_SEED, 0.008) as (world, scene, vision):
        board = chess.Board(fen)
        assert vision._promotion_floor[board.turn] >= PROMOTION_MIN_CONF_UNSURE
        assert not any(c == board.turn for c, _ in vision._sides.kept)
        scene.reset(fen)
        before = world.render()
        scene.play(board, chess.Move.from_uci(uci))
        r = vision.detect_move(fen, before, world.render())
    assert r.move_uci is None and r.desync_squares == (uci[2:4],), r
    assert "no side view of that colour is kept yet" in r.reason, r.reason
