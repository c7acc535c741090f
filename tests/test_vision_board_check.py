"""The learned vision's later board check (services/vision/board_check.py through
LearnedVision.check and LearnedCore.read_board with an expected position) on images of a real
game: ply 48 (Nb7-d8) of `run_all.sh --cell-file deploy/cells/tournament.toml
--vision-pipeline learned --seed 3` (main 45416e0), where the blind read's check took the c7
king's head for a piece on a7 and stopped the game. The images (the start, before and after
Nb7-d8) were taken from its recording with services/replay/recording_file.read_recording and
stored as JPEG (quality 85; the noisy 640x480 PNGs are 490 kB each), in tests/data/vision/."""

from __future__ import annotations

import random
from pathlib import Path

import chess
import cv2
import numpy as np
import pytest

from services.common import cell as cellfile
from services.common.cell import PAPER_CELL
from services.sim.world import SimConfig, World
from services.vision import board_check
from services.vision.learned_core import LearnedCore, intrinsics_for_cell
from tests.test_vision_learned_service import RANDOM
from tests.vision_cellfiles import STAUNTON
from tests.vision_cells import OVERHEAD, CellWorld
from tests.vision_scenes import Scene

DATA = Path(__file__).parent / "data" / "vision"
TOURNAMENT = Path(__file__).resolve().parent.parent / "deploy" / "cells" / "tournament.toml"
BEFORE_FEN = "2r5/1nk1bppp/p3p3/1p2P3/3NN1PP/4P3/PP2K3/3R4 b - - 0 24"
AFTER_FEN = "2rn4/2k1bppp/p3p3/1p2P3/3NN1PP/4P3/PP2K3/3R4 w - - 1 25"


def _image(name: str) -> np.ndarray:
    bgr = cv2.imread(str(DATA / f"tournament_ply48_{name}.jpg"), cv2.IMREAD_COLOR)
    assert bgr is not None, f"tests/data/vision/tournament_ply48_{name}.jpg is missing"
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


@pytest.fixture(scope="module")
def learned_core() -> LearnedCore:
    learned = LearnedCore(intrinsics_for_cell(cellfile.load_cell(TOURNAMENT)))
    assert learned.read_board(_image("first"), chess.STARTING_FEN).matches is True
    return learned


@pytest.fixture()
def core(learned_core: LearnedCore) -> LearnedCore:
    """The learned core with no image whose position is known since learning (a check that
    matches makes its image one): each test's check judges every square by what it shows."""
    learned_core.vision._known = None
    return learned_core


def test_a_right_board_behind_a_tall_king_matches(core: LearnedCore) -> None:
    """After Nb7-d8 a7 is empty, and the c7 king's head shows over it from this camera: the
    board matches, and the placement is the position's."""
    read = core.read_board(_image("after"), AFTER_FEN)
    assert read.mismatched == () and read.matches is True
    assert read.placement == chess.Board(AFTER_FEN).board_fen()


def _changed(fen: str, square: str, piece: str | None) -> str:
    board = chess.Board(fen)
    board.set_piece_at(
        chess.parse_square(square), chess.Piece.from_symbol(piece) if piece else None
    )
    return board.fen()


@pytest.mark.parametrize(
    ("expected", "wrong"),
    [
        (BEFORE_FEN, ("d8",)),  # the knight is on d8 (b7, behind the king, is not judged)
        # a piece where none should be (and over a5, then expected seen whole)
        (_changed(AFTER_FEN, "b5", None), ("a5", "b5")),
        (_changed(AFTER_FEN, "f6", "p"), ("f6",)),  # a piece missing
        (_changed(AFTER_FEN, "e5", "p"), ("e5",)),  # the other colour
        (_changed(AFTER_FEN, "d8", "N"), ("d8",)),
        (_changed(AFTER_FEN, "a7", "P"), ("a7",)),  # the black head over a7 is no white piece
    ],
    ids=["move-not-played", "extra", "missing", "white-as-black", "black-as-white", "head"],
)
def test_a_wrong_board_is_refused_naming_its_square(
    core: LearnedCore, expected: str, wrong: tuple[str, ...]
) -> None:
    read = core.read_board(_image("after"), expected)
    assert read.matches is False and read.mismatched == wrong


def test_a_head_reaches_only_as_high_as_its_type_was_seen(core: LearnedCore) -> None:
    """The c7 king's head over a7 is excused while no king move has shown how tall a king is
    (the whole column), and when one showed it 1.65 squares tall; had the game shown black
    kings 0.7 squares tall, what shows over a7 is no king's head but a piece."""
    vision = core.vision
    kept = dict(vision.heights)
    board = chess.Board(AFTER_FEN)
    try:
        for king, wrong in ((None, []), (1.65, []), (0.7, [chess.A7])):
            vision.heights = dict(kept)
            vision._known = None  # the check before matched: its image is known now
            if king is not None:
                vision.heights[(chess.BLACK, chess.KING)] = king
            assert vision.check(_image("after"), board)[0] == wrong, king
    finally:
        vision.heights = kept


def test_a_nearer_pieces_head_excuses_only_its_own_colour() -> None:
    """Samples of an expected empty square that show black where a nearer black piece's
    column reaches are its head; the same samples under a white piece's reach are a piece."""
    cls = np.array([0] * 28 + [board_check.BLACK] * 5)
    seen = np.ones(len(cls), bool)
    reach = np.zeros((2, len(cls)), bool)
    assert board_check.contradicts(cls, seen, reach, None)
    reach[0, 28:] = True  # a black piece's column
    assert not board_check.contradicts(cls, seen, reach, None)
    assert board_check.contradicts(cls, seen, reach[::-1].copy(), None)
    # an expected white piece: the black head is no other colour, but it shows no white
    assert board_check.contradicts(cls, seen, reach, chess.Piece(chess.PAWN, chess.WHITE))
    assert not board_check.contradicts(cls, seen, reach, chess.Piece(chess.PAWN, chess.BLACK))
    assert not board_check.contradicts(cls, ~seen, reach, None)  # nothing seen: not judged


def test_in_gray_a_white_piece_gone_from_a_dark_square_is_refused() -> None:
    """The overhead paper cell in gray, where a white piece's pale walls on a dark square show
    as the light squares (counted as its own colour there): the start matches; with the g1
    knight (a dark square) and the b1 knight (a light one) gone, both squares are named."""
    cw = CellWorld(OVERHEAD)
    try:
        scene = Scene(cw.world, random.Random(0))
        scene.reset(chess.STARTING_FEN)
        start = cw.render()
        scene.reset("rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/R1BQKB1R w KQkq - 0 1")
        gone = cw.render()
    finally:
        cw.close()
    assert start.ndim == 2 or start.shape[2] == 1
    core = LearnedCore(intrinsics_for_cell(PAPER_CELL))
    assert core.read_board(start, chess.STARTING_FEN).matches is True
    assert core.read_board(start, chess.STARTING_FEN).matches is True  # learned: checked
    read = core.read_board(gone, chess.STARTING_FEN)
    assert read.matches is False and read.mismatched == ("b1", "g1")


CXD4_BEFORE = "rnbqkbnr/pp2pppp/3p4/2p5/3PP3/5N2/PPP2PPP/RNBQKB1R b KQkq - 0 3"
CXD4_AFTER = "rnbqkbnr/pp2pppp/3p4/8/3pP3/5N2/PPP2PPP/RNBQKB1R w KQkq - 0 4"


def _staunton(name: str) -> np.ndarray:
    """Ply 6 (cxd4) of `run_all.sh --cell-file tests/data/staunton_overhead.toml
    --vision-pipeline learned --seed 1` (main 9ca22f5): the start, the images the detection
    compared, and the image after the d4 pawn was re-centred, as the vision service got them
    (lossless PNG)."""
    gray = cv2.imread(str(DATA / f"staunton_ply6_{name}.png"), cv2.IMREAD_GRAYSCALE)
    assert gray is not None, f"tests/data/vision/staunton_ply6_{name}.png is missing"
    return np.asarray(gray)


def _staunton_core() -> LearnedCore:
    learned = LearnedCore(intrinsics_for_cell(cellfile.load_cell(STAUNTON)))
    assert learned.read_board(_staunton("first"), chess.STARTING_FEN).matches is True
    return learned


def test_in_gray_a_boxwood_piece_on_maple_stands_where_its_square_is_uneven() -> None:
    """In gray a boxwood knight on maple reads as the square, and the check after d4's
    re-centring took b1's knight for missing: what is uneven there is a piece (as learning
    asks). A white piece expected on an even, empty square is still missing."""
    core = _staunton_core()
    read = core.read_board(_staunton("recentred"), CXD4_AFTER)
    assert read.matches is True and read.mismatched == ()
    board = chess.Board(CXD4_AFTER)
    board.set_piece_at(chess.E2, chess.Piece(chess.BISHOP, chess.WHITE))
    assert _staunton_core().read_board(_staunton("recentred"), board.fen()).mismatched == ("e2",)


def test_a_square_unchanged_since_a_matched_image_is_not_judged_by_its_look(
    core: LearnedCore,
) -> None:
    """With b5's pawn left out of the position, the blind check names a5 too (b5's head
    shows over it, and no piece is expected on b5 to excuse it). Once the image has matched
    the true position, a5 and b5 have not changed since: a5 holds what it held (nothing), b5
    still holds its pawn."""
    wrong = _changed(AFTER_FEN, "b5", None)
    assert core.read_board(_image("after"), wrong).mismatched == ("a5", "b5")
    assert core.read_board(_image("after"), AFTER_FEN).matches is True
    read = core.read_board(_image("after"), wrong)
    assert read.mismatched == ("b5",) and read.placement == chess.Board(AFTER_FEN).board_fen()


def test_a_piece_expected_gone_from_a_square_that_did_not_change_still_stands_there() -> None:
    """After cxd4, a board that has white's f1 bishop on e2 (a move the magnet missed): the
    bishop still stands on f1, and the blind check names only e2 (the bishop's f1 is uneven,
    as a piece's square is). Neither square changed since the detection's before-image: the
    check names both, and shows the bishop on f1 (what the conductor's re-placing picks)."""
    board = chess.Board(CXD4_AFTER)
    board.push_uci("f1e2")
    blind = _staunton_core()
    assert blind.read_board(_staunton("after"), board.fen()).mismatched == ("e2",)
    core = _staunton_core()
    core.detect_move(CXD4_BEFORE, _staunton("before"), _staunton("after"))
    read = core.read_board(_staunton("after"), board.fen())
    assert read.matches is False and read.mismatched == ("f1", "e2")
    assert read.placement == chess.Board(CXD4_AFTER).board_fen()


LOW_LAMP = RANDOM[1]
"""A random cell about the tournament camera, under one lamp 0.54 m up beside the a-file."""
AFTER_E4 = "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 1"


def test_a_low_lamps_shadow_come_beside_a_piece_is_no_piece_and_a_piece_put_there_is() -> None:
    """After e2e4 under a low lamp the pawn's long shadow lies on f4 and reads as a piece: told
    nothing of the image before, the check names f4. Since the detection's before-image f4
    has darkened as a shadow darkens a square: the board matches. A black pawn put down on f4
    darkens it by more than a shadow's factor, a white knight put down on e3 lightens it: both
    are named."""
    world = World(SimConfig(cell=LOW_LAMP, seed=0))
    try:
        scene = Scene(world, random.Random(0))
        scene.reset(chess.STARTING_FEN)
        before = world.render()
        scene.play(chess.Board(), chess.Move.from_uci("e2e4"))
        after = world.render()
        scene.put(scene.names.pop("h7"), "f4")
        scene.put(scene.names.pop("b1"), "e3")
        pieces_put = world.render()
    finally:
        world.close()
    blind = LearnedCore(intrinsics_for_cell(LOW_LAMP))
    assert blind.read_board(before, chess.STARTING_FEN).matches is True
    assert blind.read_board(after, AFTER_E4).mismatched == ("f4",)
    core = LearnedCore(intrinsics_for_cell(LOW_LAMP))
    core.read_board(before, chess.STARTING_FEN)
    core.detect_move(chess.STARTING_FEN, before, after)
    read = core.read_board(after, AFTER_E4)
    assert read.matches is True and read.mismatched == ()
    core.detect_move(chess.STARTING_FEN, before, after)  # the known image: before, again
    wrong = core.read_board(pieces_put, AFTER_E4).mismatched
    assert "f4" in wrong and "e3" in wrong, wrong
