"""The learned vision on the oblique tournament cell (deploy/cells/tournament.toml, 640x480 RGB,
50 degrees from vertical): a promotion's type from the promoted piece's side view
(services/vision/silhouette.py), learned from the pieces the game's confirmed moves put down.

Before the side view every queen promotion on this cell was read as another type: in the start
position a same-coloured piece stands behind every piece, so its learned look was that of a
queen behind a king."""

from __future__ import annotations

import random
from collections.abc import Iterator

import chess
import numpy as np
import pytest

from services.common import cell as cellfile
from services.vision import look as lk
from services.vision import silhouette as sv
from services.vision.learned import (
    SIDE_CONFIRM_CONF,
    SIDE_FEW,
    SIDE_KNIGHT_CONF,
    SIDE_MIN_CONF_APART,
    SIDE_VIEW_TOL_DEG,
    LearnedVision,
)
from tests.vision_cellfiles import SHIPPED, cell_world, intrinsics, learned_at_start, random_cells
from tests.vision_scenes import Scene

SEED = 5
TEACH = {
    "q": [("7k/8/8/8/3Q4/8/8/K7 w - - 0 1", "d4d7"), ("7k/8/8/8/5Q2/8/8/K7 w - - 0 1", "f4b8")],
    "r": [("7k/8/8/8/8/8/3R4/K7 w - - 0 1", "d2d7"), ("7k/8/8/8/8/8/6R1/K7 w - - 0 1", "g2g6")],
    "b": [("7k/8/8/8/2B5/8/8/K7 w - - 0 1", "c4e6"), ("7k/8/8/8/4B3/8/8/K7 w - - 0 1", "e4b7")],
    "n": [("7k/8/8/4N3/8/8/8/K7 w - - 0 1", "e5c6"), ("7k/8/8/8/3N4/8/8/K7 w - - 0 1", "d4e6")],
}
"""Quiet white moves of each type that a promotion can make, onto the far half (where white
promotes); black's are their mirror images."""


def _mirrored(fen: str, uci: str, white: bool) -> tuple[str, str]:
    """The ply as given (white) or its mirror image (black's pieces, ranks flipped)."""
    if white:
        return fen, uci
    move = chess.Move.from_uci(uci)
    flipped = chess.Move(
        chess.square_mirror(move.from_square),
        chess.square_mirror(move.to_square),
        move.promotion,
    )
    return chess.Board(fen).mirror().fen(), flipped.uci()


def _ply(scene: Scene, vision: LearnedVision, fen: str, uci: str) -> str | None:
    scene.reset(fen)
    before = scene.world.render()
    scene.play(chess.Board(fen), chess.Move.from_uci(uci))
    return vision.detect_move(fen, before, scene.world.render()).move_uci


Tournament = tuple[cellfile.Cell, Scene, np.ndarray]
"""The cell, its scene and the start position's image."""


@pytest.fixture(scope="module")
def tournament() -> Iterator[Tournament]:
    cell = cellfile.load_cell(SHIPPED[1])
    world = cell_world(cell, SEED)
    scene = Scene(world, random.Random(SEED), 0.008)
    scene.reset(chess.STARTING_FEN)
    first = world.render()
    yield cell, scene, first
    world.close()


def _learned(tournament: Tournament, kinds: str, white: bool) -> tuple[Scene, LearnedVision]:
    cell, scene, first = tournament
    vision = LearnedVision(intrinsics(cell))
    vision.learn(first, chess.STARTING_FEN)
    for kind in kinds:
        for fen, uci in TEACH[kind]:
            fen, uci = _mirrored(fen, uci, white)
            assert _ply(scene, vision, fen, uci) == uci
    return scene, vision


PROMOTIONS = (
    ("8/8/8/2k5/8/8/2p1K3/8 b - - 0 1", "c2c1q"),
    ("8/8/8/8/8/k6K/6p1/8 b - - 0 1", "g2g1q"),
    ("8/1k6/8/8/3q4/8/5pK1/8 b - - 0 1", "f2f1q"),
    ("8/8/8/2Kn4/8/2k5/7p/8 b - - 0 1", "h2h1q"),
    ("8/8/8/8/2k5/8/3p2K1/8 b - - 0 1", "d2d1b"),
    ("8/8/8/2K5/8/8/2kp4/2R5 b - - 0 1", "d2c1n"),
    ("8/8/8/8/6K1/8/1k2p3/3R4 b - - 0 1", "e2d1r"),
)
"""Black promotions in the bench's surroundings that the patch read as another type (queens
as knights or bishops, a bishop as a rook, a knight as a bishop, a rook as a knight)."""


def test_oblique_promotions_are_typed_by_the_side_views_the_game_showed(
    tournament: Tournament,
) -> None:
    """After two moves of each of black's types, black's promotions to each type are read
    with their type, the capture of a rook among them; the knight's (0.28) and the rook's
    (0.22, the knight next), typed below SIDE_KNIGHT_CONF, are refused, never another type."""
    scene, vision = _learned(tournament, "qrbn", white=False)
    reads = [_ply(scene, vision, fen, uci) for fen, uci in PROMOTIONS]
    assert reads[:5] == [uci for _, uci in PROMOTIONS[:5]]
    assert all(r in (uci, None) for r, (_, uci) in zip(reads, PROMOTIONS, strict=True)), reads
    kinds = {k for c, k in vision._sides.kept if not c}
    assert kinds == {chess.QUEEN, chess.ROOK, chess.BISHOP, chess.KNIGHT}


def _pawn_rank(file: str) -> str:
    """A FEN rank with a white pawn on `file`."""
    i = "abcdefgh".index(file)
    return (str(i) if i else "") + "P" + (str(7 - i) if i < 7 else "")


def test_a_promotion_the_side_views_cannot_type_is_refused(tournament: Tournament) -> None:
    """Only rooks seen from the side: a queen promotion is neither a rook nor told apart from
    the other unseen types by its height alone, so the move is refused naming its square (the
    patch would have confirmed a type)."""
    scene, vision = _learned(tournament, "r", white=True)
    fen = f"7k/{_pawn_rank('d')}/8/8/8/8/8/K7 w - - 0 1"
    scene.reset(fen)
    before = scene.world.render()
    scene.play(chess.Board(fen), chess.Move.from_uci("d7d8b"))
    r = vision.detect_move(fen, before, scene.world.render())
    assert r.move_uci is None
    assert r.desync_squares == ("d8",)
    assert "side view" in r.reason


def _sil(rows: dict[int, tuple[int, int]]) -> sv.Silhouette:
    """An outline filling columns [lo, hi) on each given row."""
    shows = np.zeros((len(sv.BILLBOARD_Z), len(sv.BILLBOARD_T)), bool)
    for z, (lo, hi) in rows.items():
        shows[z, lo:hi] = True
    return sv.Silhouette(shows, np.ones_like(shows))


VIEW_DEG = 40.0
"""Degrees off vertical the bank's tests say their outlines were seen at (ranking ignores it)."""


def test_side_views_are_compared_shifted_and_mirrored_and_a_taller_unseen_type_is_new() -> None:
    """A piece 2 columns off and mirrored is at distance 0 from itself; a rank by distance;
    an outline taller than every seen type's, with one type left unseen, is that type; one
    within their heights is not."""
    lean = _sil({z: (8, 12 + (z > 8)) for z in range(12)})
    moved = sv.Silhouette(np.roll(lean.shows, 2, axis=1)[:, ::-1], lean.seen)
    bank = sv.SilhouetteBank()
    bank.add((True, chess.ROOK), lean, VIEW_DEG)
    assert sv.distances(moved, *bank._stacks[(True, chess.ROOK)]).min() == 0.0
    bank.add((True, chess.BISHOP), _sil({z: (9, 12) for z in range(18)}), VIEW_DEG)
    bank.add((True, chess.KNIGHT), _sil({z: (7, 13) for z in range(10)}), VIEW_DEG)
    types = (chess.QUEEN, chess.ROOK, chess.BISHOP, chess.KNIGHT)
    ranked, novel = bank.rank(moved, True, types)
    assert ranked[0][0] == chess.ROOK and novel is None
    tall = _sil({z: (8, 13) for z in range(26)})
    assert bank.rank(tall, True, types)[1] == chess.QUEEN
    assert bank.rank(_sil({z: (8, 13) for z in range(15)}), True, types)[1] is None
    assert bank.rank(tall, False, types) == ([], None)


def test_side_views_rank_every_type_on_as_many_exemplars() -> None:
    """A type with many kept outlines must not win by having more chances: 24 rook outlines
    of random widths and heights, one the knight's by chance, against one knight outline;
    the knight's outline is ranked a knight, each type on its newest exemplar."""
    rng = random.Random(7)
    knight = _sil({z: (8, 13) for z in range(11)})
    bank = sv.SilhouetteBank()
    bank.add((True, chess.ROOK), knight, VIEW_DEG)
    for _ in range(23):
        lo = rng.randrange(3, 8)
        bank.add(
            (True, chess.ROOK),
            _sil({z: (lo, 21 - lo) for z in range(rng.randrange(14, 20))}),
            VIEW_DEG,
        )
    bank.add((True, chess.KNIGHT), _sil({z: (8, 13 + (z > 6)) for z in range(11)}), VIEW_DEG)
    ranked, _ = bank.rank(knight, True, (chess.ROOK, chess.KNIGHT))
    assert ranked[0][0] == chess.KNIGHT, ranked


def test_right_after_learning_an_oblique_promotion_the_patch_cannot_type_is_refused(
    tournament: Tournament,
) -> None:
    """No move seen yet, so no side view: the start position's patches (pieces half hidden by
    the one in front) took these queens and this bishop for rooks at confidence 0.05-0.08;
    such a promotion is refused naming its square, never confirmed with that type."""
    cell, scene, first = tournament
    for fen, uci in PROMOTIONS[:5]:
        vision = LearnedVision(intrinsics(cell))
        vision.learn(first, chess.STARTING_FEN)
        scene.reset(fen)
        before = scene.world.render()
        scene.play(chess.Board(fen), chess.Move.from_uci(uci))
        r = vision.detect_move(fen, before, scene.world.render())
        assert r.move_uci is None, uci
        assert r.desync_squares == (uci[2:4],)
        assert "patch" in r.reason


def _queen_promotion(
    tournament: Tournament, kinds: str
) -> tuple[LearnedVision, str, np.ndarray, np.ndarray, sv.Silhouette]:
    """A vision taught white's `kinds`, the fen, images and side view of a d7d8q promotion
    it has read once (so its change mask is set)."""
    scene, vision = _learned(tournament, kinds, white=True)
    fen = f"7k/{_pawn_rank('d')}/8/8/8/8/8/K7 w - - 0 1"
    scene.reset(fen)
    before = scene.world.render()
    scene.play(chess.Board(fen), chess.Move.from_uci("d7d8q"))
    after = scene.world.render()
    vision.detect_move(fen, before, after)
    own = vision._side_view(chess.Board(fen), chess.Move.from_uci("d7d8q"), after)
    assert own is not None and own.shows.any()
    return vision, fen, before, after, own


def test_a_promotion_is_refused_while_a_type_has_too_few_side_views(
    tournament: Tournament,
) -> None:
    """The queen promotion's own outline kept as the queen's, one outline of the rook and
    the bishop: confirmed only once SIDE_FEW outlines of the knight are kept too (a
    knight's outline changes as it turns), and refused while the bishop has none."""
    vision, fen, before, after, own = _queen_promotion(tournament, "r")
    rook = vision._sides.kept[(True, chess.ROOK)]
    assert rook
    other = sv.Silhouette(np.roll(own.shows, 6, axis=0), own.seen)  # far from the queen's
    d8 = vision._off_vertical(chess.D8)
    vision._sides.add((True, chess.QUEEN), own, d8)
    for _ in range(SIDE_FEW - 1):
        vision._sides.add((True, chess.KNIGHT), other, d8)
    for kind in (chess.BISHOP, chess.KNIGHT, None):
        r = vision.detect_move(fen, before, after)
        if kind is None:
            assert r.move_uci == "d7d8q", r.reason
        else:
            assert r.move_uci is None and "too few side views" in r.reason, r
            assert r.desync_squares == ("d8",)
            vision._sides.add((True, kind), other, d8)


LOW_LAMP = random_cells(6, 20261230, tuple(cellfile.load_cell(p) for p in SHIPPED))[5]
"""`bench_vision.py --cell-file shipped --randomize 6 --seed 20261230`'s sixth cell: about the
tournament cell, under a single lamp 0.5 m above the table: its start image shows cast
shadows."""


def test_under_cast_shadows_a_dark_promotion_needs_two_outlines_of_every_type() -> None:
    """From the side a black piece's outline takes in whatever as dark lies behind it: under
    this lamp the bench kept black's queen once and confirmed 20 black promotions as another
    type. With the promotion's own outline kept once as the queen's and two of every other
    type, c2c1q is refused naming the counts; with it kept twice, confirmed."""
    with learned_at_start(LOW_LAMP, 20261230, 0.008) as (world, scene, vision):
        fen, uci = "8/8/8/2k5/8/8/2p1K3/8 b - - 0 1", "c2c1q"
        scene.reset(fen)
        before = world.render()
        scene.play(chess.Board(fen), chess.Move.from_uci(uci))
        after = world.render()
        vision.detect_move(fen, before, after)
        own = vision._side_view(chess.Board(fen), chess.Move.from_uci(uci), after)
        assert own is not None and own.shows.any()
        other = sv.Silhouette(np.roll(own.shows, 6, axis=0), own.seen)
        c1 = vision._off_vertical(chess.C1)
        for kind in (chess.ROOK, chess.BISHOP, chess.KNIGHT):
            for _ in range(2):
                vision._sides.add((False, kind), other, c1)
        for queens in (1, 2):
            vision._sides.add((False, chess.QUEEN), own, c1)
            r = vision.detect_move(fen, before, after)
            if queens == 2:
                assert r.move_uci == uci, r.reason
            else:
                assert r.move_uci is None and "too few side views" in r.reason, r
                assert "queen 1" in r.reason and "queen 2" in r.reason, r.reason
                assert r.desync_squares == ("c1",)


def _trimmed(sil: sv.Silhouette, rows: int) -> sv.Silhouette:
    """The outline with its top `rows` shown rows cleared."""
    shows = sil.shows.copy()
    for z in np.nonzero(shows.any(axis=1))[0][::-1][:rows]:
        shows[z] = False
    return sv.Silhouette(shows, sil.seen)


def test_a_side_view_that_ranks_the_knight_near_the_top_is_confirmed_only_when_clearer(
    tournament: Tournament,
) -> None:
    """Kept outlines that rank a queen promotion a queen, the knight next, at a confidence
    between SIDE_CONFIRM_CONF and SIDE_KNIGHT_CONF: refused (a knight's outlines, turned
    every way, come near other types' by chance); with the knight ranked last, confirmed."""
    vision, fen, before, after, own = _queen_promotion(tournament, "")
    far = sv.Silhouette(np.roll(own.shows, 6, axis=0), own.seen)

    d8 = vision._off_vertical(chess.D8)

    def dist(a: sv.Silhouette) -> float:
        bank = sv.SilhouetteBank()
        bank.add((True, chess.QUEEN), a, d8)
        return float(sv.distances(own, *bank._stacks[(True, chess.QUEEN)]).min())

    pairs = [
        (q, k)
        for q in range(1, 6)
        for k in range(q + 1, 10)
        if dist(_trimmed(own, k)) > 0
        and SIDE_CONFIRM_CONF
        < 1 - dist(_trimmed(own, q)) / dist(_trimmed(own, k))
        < SIDE_KNIGHT_CONF
    ]
    assert pairs, "no trim puts the knight's confidence between the two floors"
    q, k = pairs[0]
    for near, kind in ((chess.KNIGHT, None), (chess.ROOK, "d7d8q")):
        vision._sides = sv.SilhouetteBank()
        vision._sides.add((True, chess.QUEEN), _trimmed(own, q), d8)
        for t in (chess.ROOK, chess.BISHOP, chess.KNIGHT):
            for _ in range(SIDE_FEW):
                vision._sides.add((True, t), _trimmed(own, k) if t == near else far, d8)
        r = vision.detect_move(fen, before, after)
        assert r.move_uci == kind, r.reason
        if kind is None:
            assert "side view" in r.reason and str(SIDE_KNIGHT_CONF) in r.reason, r.reason


def _queen_over_rook_trims(own: sv.Silhouette, color: bool) -> tuple[int, int]:
    """Rows (q, k) to trim off a queen promotion's own outline so that, kept as the queen's
    and the rook's, they rank it a queen, the rook next, at a confidence between
    SIDE_KNIGHT_CONF and SIDE_MIN_CONF_APART."""

    def conf(q: int, k: int) -> float:
        bank = sv.SilhouetteBank()
        bank.add((color, chess.QUEEN), _trimmed(own, q), VIEW_DEG)
        bank.add((color, chess.ROOK), _trimmed(own, k), VIEW_DEG)
        (first, d1), (_, d2) = bank.rank(own, color, (chess.QUEEN, chess.ROOK))[0]
        return 1 - d1 / d2 if first == chess.QUEEN and d2 > 0 else 0.0

    pairs = [
        (q, k)
        for q in range(1, 6)
        for k in range(q + 1, 10)
        if SIDE_KNIGHT_CONF < conf(q, k) < SIDE_MIN_CONF_APART
    ]
    assert pairs, "no trim puts the confidence between the two floors"
    return pairs[0]


def _read_at_apart_floor(
    vision: LearnedVision,
    ply: tuple[str, np.ndarray, np.ndarray],
    square: str,
    color: bool,
    kept: list[tuple[int, sv.Silhouette, float]],
    kind: str | None,
) -> None:
    """Read the promotion `ply` (fen, before, after) with only `kept` (type, outline, degrees
    off vertical) as `color`'s side views: `kind` confirmed, or (None) refused below
    SIDE_MIN_CONF_APART naming the promotion's `square`."""
    fen, before, after = ply
    vision._sides = sv.SilhouetteBank()
    for t, sil, deg in kept:
        vision._sides.add((color, t), sil, deg)
    r = vision.detect_move(fen, before, after)
    assert r.move_uci == kind, r.reason
    if kind is None:
        assert "side view" in r.reason and str(SIDE_MIN_CONF_APART) in r.reason, r.reason
        assert r.desync_squares == (square,), r


def test_a_side_view_whose_rival_was_kept_only_from_another_view_is_confirmed_only_when_clear(
    tournament: Tournament,
) -> None:
    """Kept outlines that rank a queen promotion a queen, a rook next, at a confidence
    between SIDE_CONFIRM_CONF and SIDE_MIN_CONF_APART: refused while every rook outline was
    seen more than SIDE_VIEW_TOL_DEG off d8's view (from elsewhere a rook looks otherwise,
    so it is not ruled out); with the same outlines kept at d8's view, confirmed."""
    vision, fen, before, after, own = _queen_promotion(tournament, "")
    far = sv.Silhouette(np.roll(own.shows, 6, axis=0), own.seen)
    d8 = vision._off_vertical(chess.D8)

    q, k = _queen_over_rook_trims(own, True)
    for rook_deg, kind in ((d8 + SIDE_VIEW_TOL_DEG + 1, None), (d8, "d7d8q")):
        kept = [(chess.QUEEN, _trimmed(own, q), d8), (chess.ROOK, _trimmed(own, k), rook_deg)]
        kept += [(t, far, d8) for t in (chess.BISHOP, chess.KNIGHT)] * SIDE_FEW
        _read_at_apart_floor(vision, (fen, before, after), "d8", True, kept, kind)


def test_a_dark_promotion_with_one_outline_of_a_type_kept_is_confirmed_only_when_clear(
    tournament: Tournament,
) -> None:
    """Black, the darker colour on this cell (no cast shadows in its first image): kept
    outlines that rank a queen promotion a queen, a rook next, at a confidence between
    SIDE_KNIGHT_CONF and SIDE_MIN_CONF_APART: refused while the queen and the rook have one
    outline each (a dark piece's outline takes in what is as dark behind it, so one may be a
    poor view of its type); with SIDE_FEW of each, confirmed."""
    scene, vision = _learned(tournament, "", white=False)
    assert vision.look is not None and lk.darker(vision.look) == chess.BLACK
    assert not vision._cast_shadows
    fen, uci = "k7/8/8/8/8/8/3p4/7K b - - 0 1", "d2d1q"
    scene.reset(fen)
    before = scene.world.render()
    scene.play(chess.Board(fen), chess.Move.from_uci(uci))
    after = scene.world.render()
    vision.detect_move(fen, before, after)
    own = vision._side_view(chess.Board(fen), chess.Move.from_uci(uci), after)
    assert own is not None and own.shows.any()
    far = sv.Silhouette(np.roll(own.shows, 6, axis=0), own.seen)
    d1 = vision._off_vertical(chess.D1)

    q, k = _queen_over_rook_trims(own, False)
    for each, kind in ((1, None), (SIDE_FEW, uci)):
        kept = [(chess.QUEEN, _trimmed(own, q), d1), (chess.ROOK, _trimmed(own, k), d1)] * each
        kept += [(t, far, d1) for t in (chess.BISHOP, chess.KNIGHT)] * SIDE_FEW
        _read_at_apart_floor(vision, (fen, before, after), "d1", False, kept, kind)
