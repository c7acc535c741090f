"""The conductor's pure core: move input, rules, piece bookkeeping, the loop's fault handling."""

from __future__ import annotations

import math
import threading
from typing import Any

import chess
import pytest

from schemas.messages import (
    ArmTrajectory,
    BestMoveReply,
    DetectMoveReply,
    GameOptions,
    GameState,
    Image,
    PiecePose,
    PiecePoses,
    PlanReply,
    PlanRequest,
    PlyRecord,
    ReadBoardReply,
)
from services.common import geometry as g
from services.common.cell import MagnetSpec
from services.common.chess_moves import anatomy
from services.conductor.game import Game, GameRecord, MoveInputError, parse_move, termination
from services.conductor.loop import Conductor, Hooks, Sides
from services.conductor.ports import GameEnd, GameFault
from services.conductor.repair import SEARCH_TURNS


def test_parse_move_accepts_san_and_uci_and_refuses_with_reasons() -> None:
    board = chess.Board()
    assert parse_move(board, "Nf3") == chess.Move.from_uci("g1f3")
    assert parse_move(board, " e2e4 ") == chess.Move.from_uci("e2e4")
    with pytest.raises(MoveInputError, match="not legal here"):
        parse_move(board, "e2e5")
    with pytest.raises(MoveInputError, match="not legal here"):
        parse_move(board, "Ke2")
    with pytest.raises(MoveInputError, match="cannot read"):
        parse_move(board, "hello")
    with pytest.raises(MoveInputError, match="empty"):
        parse_move(board, "   ")


def test_termination_covers_automatic_endings() -> None:
    assert termination(chess.Board("7k/6Q1/6K1/8/8/8/8/8 b - - 0 1")) == ("1-0", "checkmate")
    assert termination(chess.Board("7k/5Q2/6K1/8/8/8/8/8 b - - 0 1")) == ("1/2-1/2", "stalemate")
    assert termination(chess.Board("8/8/4k3/8/8/4K3/8/8 w - - 0 1")) == (
        "1/2-1/2",
        "insufficient_material",
    )
    assert termination(chess.Board("8/8/4k3/8/8/4K3/8/R7 w - - 150 100")) == (
        "1/2-1/2",
        "seventyfive_moves",
    )
    assert termination(chess.Board()) is None


def test_hand_teleports_and_bookkeeping_for_special_moves() -> None:
    game = Game.new("r3k2r/6P1/8/3pP3/8/8/8/R3K2R w KQkq d6 0 1")
    ep = chess.Move.from_uci("e5d6")
    assert [(t.piece, t.space) for t in game.hand_teleports(ep)] == [
        (game.record.pieces["d5"], "off"),
        (game.record.pieces["e5"], "d6"),
    ]
    tray_w = game.record.tray_used["w"]
    game.advance(ep, by_robot=False)
    assert game.record.tray_used["w"] == tray_w + 1  # black pawn -> the captor's (w) tray
    game.advance(chess.Move.from_uci("e8c8"), by_robot=True)
    assert game.record.pieces["d8"] == "blackrook1" and game.record.pieces["c8"] == "blackking1"
    promo = chess.Move.from_uci("g7g8q")
    pawn = game.record.pieces["g7"]
    steps = game.hand_teleports(promo)
    assert [t.space for t in steps] == ["off", "g8"] and steps[0].piece == pawn
    assert steps[1].piece == "whitequeen2"
    game.advance(promo, by_robot=True)
    assert game.record.pieces["g8"] == "whitequeen2"
    assert "whitequeen2" in game.record.reserve_used
    assert game.next_reserve("white", "queen") == "whitequeen3"


def test_state_round_trips_and_replays_the_board() -> None:
    game = Game.new()
    for uci in ("e2e4", "e7e5", "g1f3"):
        game.advance(chess.Move.from_uci(uci), by_robot=True)
    again = Game(GameRecord.from_json(game.record.to_json()))
    assert again.fen == game.fen and again.record.pieces == game.record.pieces
    assert "1. e4 e5 2. Nf3" in again.pgn()


class FakePorts:
    """Ports for the pure loop test: executes moves on a python-chess board as 'the robot'."""

    def __init__(self, game: Game, *, vision_lies: bool, board_matches: bool):
        self.game, self.vision_lies, self.board_matches = game, vision_lies, board_matches
        self.published: list[GameState] = []

    def image(self) -> Image:
        return Image(width_px=1, height_px=1, encoding="mono8", stamp_s=1.0, data_b64="AA==")

    def teleport(self, piece: str, space: str) -> None: ...
    def reset(self, fen: str) -> None: ...

    def best_move(
        self, board: chess.Board, color: str, movetime_s: float | None = None
    ) -> BestMoveReply:
        move = sorted(board.legal_moves, key=lambda m: m.uci())[0]
        return BestMoveReply(move=anatomy(board, move))

    def plan(self, request: PlanRequest) -> PlanReply:
        return PlanReply(
            actions=(), trajectory=ArmTrajectory(arm="w", sample_period_s=0.01, points=())
        )

    def execute(self, trajectory: ArmTrajectory) -> float:
        return 2.5

    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply:
        if self.vision_lies:
            return DetectMoveReply(
                move_uci=None,
                confidence=0.0,
                desync_squares=("e4",),
                reason="no legal move explains it",
            )
        move = sorted(chess.Board(fen).legal_moves, key=lambda m: m.uci())[0]
        return DetectMoveReply(move_uci=move.uci(), confidence=0.99)

    def record_vision_inputs(self, fen: str, before: Image, after: Image) -> None:
        pass

    def read_board(
        self, image: Image, expected_fen: str | None, offsets_of: tuple[str, ...] | None = None
    ) -> ReadBoardReply:
        return ReadBoardReply(
            placement="",
            matches_expected=self.board_matches,
            mismatched_squares=() if self.board_matches else ("e4", "e2"),
        )

    def truth(self) -> PiecePoses | None:
        x, y = g.square_center("a3")
        return PiecePoses(
            stamp_s=1.0,
            poses=(PiecePose(piece="whitepawn1", x_m=x + 0.001, y_m=y, z_m=0.0, tilt_rad=0.0),),
        )

    def publish(self, state: GameState, image: Image | None) -> None:
        self.published.append(state)

    def notes(self) -> list[str]:
        return []


def test_loop_advances_on_a_confirmed_move_and_reports_it() -> None:
    game = Game.new()
    ports = FakePorts(game, vision_lies=False, board_matches=True)
    row = Conductor(game, ports, Sides()).play_ply()
    assert row.move_uci == "a2a3" and row.detection_ok and row.faults == ()
    assert row.placement_error_mm == {"whitepawn1": pytest.approx(1.0)}
    assert game.ply == 1 and ports.published[0].last_move_uci == "a2a3"


def test_loop_resyncs_by_full_read_or_stops_without_advancing() -> None:
    game = Game.new()
    row = Conductor(game, FakePorts(game, vision_lies=True, board_matches=True), Sides()).play_ply()
    assert not row.detection_ok and game.ply == 1
    assert any("resync" in f for f in row.faults)

    game = Game.new()
    with pytest.raises(GameFault, match="squares e4, e2 differ"):
        Conductor(game, FakePorts(game, vision_lies=True, board_matches=False), Sides()).play_ply()
    assert game.ply == 0 and game.record.pending_uci == "a2a3"


class KnockedKnight(FakePorts):
    """The robot's a2a3 is made, but its arm knocked black's g8 knight onto h6: vision cannot
    read the move, the board read shows the knight off its square until an arm re-places it."""

    def __init__(self, game: Game):
        super().__init__(game, vision_lies=True, board_matches=False)
        self.executed = 0

    def execute(self, trajectory: ArmTrajectory) -> float:
        self.executed += 1
        return super().execute(trajectory)

    def read_board(
        self, image: Image, expected_fen: str | None, offsets_of: tuple[str, ...] | None = None
    ) -> ReadBoardReply:
        if self.executed >= 2:  # the move, then the re-placing
            return ReadBoardReply(placement="", matches_expected=True, mismatched_squares=())
        seen = chess.Board()
        seen.push_uci("a2a3")
        seen.remove_piece_at(chess.G8)
        seen.set_piece_at(chess.H6, chess.Piece(chess.KNIGHT, chess.BLACK))
        return ReadBoardReply(
            placement=seen.board_fen(), matches_expected=False, mismatched_squares=("g8", "h6")
        )


def _knocked_ply(sides: Sides, hand_seen: bool | None) -> tuple[Game, KnockedKnight, PlyRecord]:
    game = Game.new()
    ports = KnockedKnight(game)
    hooks = Hooks(hand_seen=None if hand_seen is None else lambda: hand_seen)
    row = Conductor(game, ports, sides, hooks=hooks).play_ply()
    return game, ports, row


PUT_BACK = r"the black knight left g8 \(seen on h6\): put it back on g8"


@pytest.mark.parametrize(
    ("sides", "hand_seen"),
    [(Sides(), None), (Sides(), False), (Sides(black="human"), False)],
    ids=["robots-no-monitor", "robots-no-hand-seen", "human-no-hand-seen"],
)
def test_a_piece_the_arm_knocked_off_its_square_is_re_placed_by_the_arm(
    sides: Sides, hand_seen: bool | None
) -> None:
    game, ports, row = _knocked_ply(sides, hand_seen)
    assert game.ply == 1 and ports.executed == 2
    assert any("lay on h6 instead of g8" in f for f in row.faults), row.faults


@pytest.mark.parametrize(
    ("sides", "hand_seen"),
    [(Sides(black="human"), None), (Sides(black="human"), True), (Sides(), True)],
    ids=["human-no-monitor", "human-hand-seen", "robots-spectator-hand-seen"],
)
def test_a_piece_a_hand_may_have_moved_is_asked_back_not_re_placed(
    sides: Sides, hand_seen: bool | None
) -> None:
    with pytest.raises(GameFault, match=PUT_BACK):
        _knocked_ply(sides, hand_seen)


class MissedPawn(FakePorts):
    """The a2 pawn stands `off_m` from its square's centre, where vision does not measure it:
    the robot's a2a3 leaves it on a2, and an arm's pick grips it only within the magnet's grip
    radius of where it stands. Until one does, the board read shows it on a2 (typed a bishop:
    a blind read's type) and a3 empty; from read `extra_from` on, also a change on h7."""

    def __init__(
        self,
        game: Game,
        off_m: tuple[float, float],
        extra_from: int = 99,
        *,
        a3_hidden: bool = False,
    ):
        super().__init__(game, vision_lies=True, board_matches=False)
        self.a3_hidden = a3_hidden
        """The read cannot check a3 (an oblique camera's square behind nearer pieces)."""
        x, y = g.square_center("a2")
        self.at = (x + off_m[0], y + off_m[1])
        self.picks: list[tuple[float, float]] = []
        self.gripped = False
        self.reads = 0
        self.extra_from = extra_from

    def plan(self, request: PlanRequest) -> PlanReply:
        for fix in request.repositions:
            self.picks.append((fix.x_m, fix.y_m))
            near = math.dist((fix.x_m, fix.y_m), self.at) <= MagnetSpec().grip_radius_m
            self.gripped = self.gripped or near
        return super().plan(request)

    def read_board(
        self, image: Image, expected_fen: str | None, offsets_of: tuple[str, ...] | None = None
    ) -> ReadBoardReply:
        self.reads += 1
        if self.gripped:
            return ReadBoardReply(placement="", matches_expected=True, mismatched_squares=())
        seen = chess.Board()
        seen.set_piece_at(chess.A2, chess.Piece(chess.BISHOP, chess.WHITE))
        wrong: tuple[str, ...] = ("a2",) if self.a3_hidden else ("a3", "a2")
        if self.reads >= self.extra_from:
            seen.remove_piece_at(chess.H7)
            wrong += ("h7",)
        return ReadBoardReply(
            placement=seen.board_fen(), matches_expected=False, mismatched_squares=wrong
        )


@pytest.mark.parametrize("a3_hidden", [False, True], ids=["a3-seen", "a3-hidden"])
def test_a_piece_the_magnet_missed_is_sought_about_its_square_until_gripped(
    a3_hidden: bool,
) -> None:
    game = Game.new()
    ports = MissedPawn(game, (-0.0105, 0.004), a3_hidden=a3_hidden)
    row = Conductor(game, ports, Sides()).play_ply()
    assert game.ply == 1 and ports.gripped
    x, y = g.square_center("a2")
    assert ports.picks[0] == (x, y) and len(ports.picks) > 1  # the centre missed it
    assert all(math.dist(p, (x, y)) < MagnetSpec().grip_radius_m for p in ports.picks)
    assert any(
        f"lay on a2 instead of a3 (missed?); re-placed on a3, gripped at pick {len(ports.picks)}"
        in f
        for f in row.faults
    ), row.faults


def test_a_piece_sought_in_vain_or_a_board_changed_otherwise_stops_the_game() -> None:
    game = Game.new()
    ports = MissedPawn(game, (0.02, 0.0))
    with pytest.raises(GameFault, match="squares a3, a2 differ"):
        Conductor(game, ports, Sides()).play_ply()
    assert len(ports.picks) == 1 + len(SEARCH_TURNS) and game.ply == 0

    game = Game.new()
    ports = MissedPawn(game, (0.02, 0.0), extra_from=3)  # the move's read, then two picks
    with pytest.raises(GameFault, match="squares a3, a2, h7 differ"):
        Conductor(game, ports, Sides()).play_ply()
    assert len(ports.picks) == 2 and game.ply == 0


class CallLog(FakePorts):
    """FakePorts that log each call: images made, the positions asked and planned, the
    images each detection compared."""

    def __init__(self, game: Game, *, vision_lies: bool = False, ahead_plies: int = 99):
        super().__init__(game, vision_lies=vision_lies, board_matches=True)
        self.calls: list[tuple[str, object]] = []
        self.images: list[Image] = []
        self.ahead_plies = ahead_plies
        """The first plies whose execution lasts until the next ply's plan was asked for (as
        a real motion outlasts it), at most 5 s."""
        self.executed = 0
        self.planned_ahead = threading.Event()

    def execute(self, trajectory: ArmTrajectory) -> float:
        self.executed += 1
        if self.executed <= self.ahead_plies:
            self.planned_ahead.wait(5.0)
        self.planned_ahead.clear()
        return super().execute(trajectory)

    def image(self) -> Image:
        self.images.append(super().image())
        return self.images[-1]

    def which(self, image: Image) -> int:
        """The image's number (its identity: all fake images are equal)."""
        return next(i for i, made in enumerate(self.images) if made is image)

    def best_move(
        self, board: chess.Board, color: str, movetime_s: float | None = None
    ) -> BestMoveReply:
        self.calls.append(("engine", board.fen()))
        return super().best_move(board, color)

    def plan(self, request: PlanRequest) -> PlanReply:
        self.calls.append(("plan", request.fen))
        if request.fen != self.game.board.fen():
            self.planned_ahead.set()
        return super().plan(request)

    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply:
        self.calls.append(("detect", (self.which(before), self.which(after))))
        return super().detect(fen, before, after)


def test_clean_plies_chain_their_images_and_use_the_move_and_plan_prepared_ahead() -> None:
    game = Game.new()
    ports = CallLog(game, ahead_plies=2)
    conductor = Conductor(game, ports, Sides())
    conductor.last_ply = 3
    rows = [conductor.play_ply() for _ in range(3)]
    assert [r.move_uci for r in rows] == ["a2a3", "a7a5", "a1a2"]
    # Images 0 (before ply 1), 1, 2, 3: each ply's after-image is the next one's before.
    assert [c[1] for c in ports.calls if c[0] == "detect"] == [(0, 1), (1, 2), (2, 3)]
    assert len(ports.images) == 4
    # One engine search and one plan per ply, the next ply's asked before this ply's detection.
    after_1 = "rnbqkbnr/pppppppp/8/8/8/P7/1PPPPPPP/RNBQKBNR b KQkq - 0 1"
    assert ports.calls.index(("plan", after_1)) < ports.calls.index(("detect", (0, 1)))
    assert [c[0] for c in ports.calls].count("engine") == 3
    assert [c[0] for c in ports.calls].count("plan") == 3
    assert rows[0].timing.ahead_ms == 0.0 and rows[1].timing.ahead_ms > 0.0
    assert game.ply == 3


def test_a_ply_with_a_fault_or_a_recovery_drops_the_reused_image_and_the_prepared_work() -> None:
    game = Game.new()
    ports = CallLog(game, vision_lies=True)
    conductor = Conductor(game, ports, Sides())
    first = conductor.play_ply()
    assert any("resync" in f for f in first.faults)
    ports.vision_lies = False
    conductor.play_ply()
    # Ply 2 took a fresh before-image (2) and asked the engine and planner again.
    assert [c[1] for c in ports.calls if c[0] == "detect"] == [(0, 1), (2, 3)]
    after_1 = game.record.plies[0].fen_after
    assert ports.calls.count(("engine", after_1)) == 2
    conductor.forget()
    conductor.play_ply()
    assert [c[1] for c in ports.calls if c[0] == "detect"][-1] == (4, 5)
    assert ports.calls.count(("engine", game.record.plies[1].fen_after)) == 2
    assert [r.move_uci for r in game.record.plies] == ["a2a3", "a7a5", "a1a2"]


def test_human_input_is_asked_again_after_a_refusal() -> None:
    game = Game.new()
    typed = iter(["e2e5", "Qh5", "e4"])
    refusals: list[str] = []
    conductor = Conductor(
        game,
        FakePorts(game, vision_lies=False, board_matches=True),
        Sides(white="human"),
        hooks=Hooks(human_input=lambda b, p: next(typed), on_prompt_error=refusals.append),
    )
    assert conductor.read_human_move() == chess.Move.from_uci("e2e4")
    assert len(refusals) == 2 and "not legal" in refusals[0]


def test_pgn_tags_name_the_engines_the_site_and_why_the_game_ended() -> None:
    from services.conductor.pgn_tags import finish, headers_for

    game = Game.new(
        options=GameOptions(
            white="robot",
            black="human",
            skill_white=3,
            engine_white="Toga II 3.0",
            skill_emulated_white=True,
            site="udp://192.0.2.7:8555",
        )
    )
    game.advance(chess.Move.from_uci("f2f3"), by_robot=True)
    for uci in ("e7e5", "g2g4", "d8h4"):
        game.advance(chess.Move.from_uci(uci), by_robot=False)
    over = termination(game.board)
    assert over is not None
    finish(game, *over)
    pgn = game.pgn(headers_for(game))
    assert '[White "ChessBot robot (Toga II 3.0, skill 3 emulated)"]' in pgn
    assert '[Black "Human"]' in pgn and '[BlackType "human"]' in pgn
    assert '[Site "udp://192.0.2.7:8555"]' in pgn and '[PlyCount "4"]' in pgn
    # The standard's Termination value; the detail is a comment on the result.
    assert '[Termination "normal"]' in pgn
    assert pgn.rstrip().endswith("Qh4# { White checkmated } 0-1")


def test_pgn_termination_takes_the_standard_values() -> None:
    from services.conductor.game import pgn_termination

    for token in (
        "checkmate",
        "stalemate",
        "threefold_repetition",
        "fifty_moves",
        "fivefold_repetition",
        "seventyfive_moves",
        "insufficient_material",
        "resignation",
    ):
        assert pgn_termination(token, "1/2-1/2") == "normal"
    assert pgn_termination("time_forfeit", "1-0") == "time forfeit"
    assert pgn_termination("timeout_vs_insufficient_material", "1/2-1/2") == "time forfeit"
    assert pgn_termination("max_plies", "*") == pgn_termination(None, "*") == "unterminated"
    assert pgn_termination("pgn_end", "1-0", "Adjudication") == "adjudication"
    assert pgn_termination("pgn_end", "1-0", "mate on the board") == "normal"


def test_null_moves_and_commands_at_the_prompt() -> None:
    game = Game.new()
    for text in ("--", "0000", "Z0", "@@@@"):
        with pytest.raises(MoveInputError, match="null move"):
            parse_move(game.board, text)
    shown: list[str] = []
    typed = iter(["draw", "help", "resign"])
    refusals: list[str] = []
    conductor = Conductor(
        game,
        FakePorts(game, vision_lies=False, board_matches=True),
        Sides(white="human"),
        hooks=Hooks(
            human_input=lambda b, p: next(typed), on_prompt_error=refusals.append, show=shown.append
        ),
    )
    with pytest.raises(GameEnd) as ended:
        conductor.read_human_move()
    assert (ended.value.result, ended.value.termination) == ("0-1", "resignation")
    assert "no draw to claim" in refusals[0]
    assert shown[0].startswith("8 ♜ ♞ ♝ ♛ ♚ ♝ ♞ ♜") and "legal moves:" in shown[1]


def test_draw_claims_follow_the_rules() -> None:
    from services.conductor.game import claimable_draw

    # Fifty moves without a capture or pawn move: claimable; one short of it: not.
    assert claimable_draw(chess.Board("4k3/8/8/8/8/8/8/R3K3 w - - 100 80")) == "fifty_moves"
    assert claimable_draw(chess.Board("4k3/8/8/8/8/8/8/R3K3 w - - 99 80")) is None
    # "draw MOVE": the move that repeats the position a third time is played, then granted.
    game = Game.new()
    for uci in ("g1f3", "g8f6", "f3g1", "f6g8", "g1f3", "g8f6", "f3g1"):
        game.advance(chess.Move.from_uci(uci), by_robot=True)
    typed = iter(["draw Nf6", "draw Ng8"])
    refusals: list[str] = []
    conductor = Conductor(
        game,
        FakePorts(game, vision_lies=False, board_matches=True),
        Sides(black="human"),
        hooks=Hooks(human_input=lambda b, p: next(typed), on_prompt_error=refusals.append),
    )
    assert conductor.read_human_move() == chess.Move.from_uci("f6g8")
    assert "Nf6 is not legal here" in refusals[0]
    assert conductor.claim_after is not None
    assert conductor.claim_after.termination == "threefold_repetition"
    assert conductor.claim_after.text == ("draw claimed by Black with Ng8: threefold repetition")


def _repeated(times: int) -> Game:
    """A game whose start position has occurred `times` times, white to move."""
    game = Game.new()
    for _ in range(times - 1):
        for uci in ("g1f3", "g8f6", "f3g1", "f6g8"):
            game.advance(chess.Move.from_uci(uci), by_robot=True)
    return game


def test_a_claim_at_a_twofold_repetition_is_refused_and_the_game_goes_on() -> None:
    from services.conductor.game import claimable_draw

    game = _repeated(2)
    assert game.board.is_repetition(2) and claimable_draw(game.board) is None
    typed = iter(["draw", "e4"])
    refusals: list[str] = []
    conductor = Conductor(
        game,
        FakePorts(game, vision_lies=False, board_matches=True),
        Sides(white="human"),
        hooks=Hooks(human_input=lambda b, p: next(typed), on_prompt_error=refusals.append),
    )
    assert conductor.read_human_move() == chess.Move.from_uci("e2e4")
    assert refusals == [
        "refused: no draw to claim: this position has occurred 2 time(s), a "
        "claim needs 3; 2 of 50 moves without a capture or pawn move"
    ]
    # Robots are not entitled either: they play on.
    row = Conductor(
        game, FakePorts(game, vision_lies=False, board_matches=True), Sides()
    ).play_ply()
    assert row.ply == 5


class ScoringPorts(FakePorts):
    """FakePorts whose engine scores every position `score_cp` for the side to move, and
    whose move is the knight shuffle that repeats the start position."""

    def __init__(self, game: Game, score_cp: int):
        super().__init__(game, vision_lies=False, board_matches=True)
        self.score_cp = score_cp

    def best_move(
        self, board: chess.Board, color: str, movetime_s: float | None = None
    ) -> BestMoveReply:
        shuffle = {chess.Move.from_uci(u) for u in ("g1f3", "f3g1", "g8f6", "f6g8")}
        move = next(m for m in board.legal_moves if m in shuffle)
        return BestMoveReply(move=anatomy(board, move), score_cp=self.score_cp)

    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply:
        return DetectMoveReply(move_uci=self.game.record.pending_uci, confidence=0.99)


def test_robots_claim_the_moment_they_are_entitled() -> None:
    game = _repeated(3)  # white to move in a position seen three times
    with pytest.raises(GameEnd) as ended:
        Conductor(game, ScoringPorts(game, 0), Sides()).play_ply()
    assert (ended.value.result, ended.value.termination) == ("1/2-1/2", "threefold_repetition")
    assert ended.value.text == "draw claimed by White: threefold repetition"
    # With its move: the robot's Ng1 repeats the position a third time and claims with it.
    game = _repeated(2)
    for uci in ("g1f3", "g8f6", "f3g1"):
        game.advance(chess.Move.from_uci(uci), by_robot=True)
    conductor = Conductor(game, ScoringPorts(game, 0), Sides())
    conductor.play_ply()
    assert conductor.claim_after is not None
    assert conductor.claim_after.text == ("draw claimed by Black with Ng8: threefold repetition")
    # --no-draw-claims: plays on.
    game = _repeated(3)
    conductor = Conductor(game, ScoringPorts(game, 0), Sides(), draw_claims=False)
    assert conductor.play_ply().move_uci == "g1f3" and conductor.claim_after is None


def test_a_robot_playing_a_human_claims_unless_its_engine_sees_more_than_half_a_pawn() -> None:
    for score, claims in ((50, True), (-300, True), (51, False)):
        game = _repeated(3)
        ports = ScoringPorts(game, score)
        conductor = Conductor(game, ports, Sides(black="human"))
        if claims:
            with pytest.raises(GameEnd, match="draw claimed by White: threefold"):
                conductor.play_ply()
        else:
            assert conductor.play_ply().move_uci == "g1f3"


def test_clock_rules() -> None:
    from services.conductor.clock import (
        MIN_THINK_S,
        TimeControl,
        clock_text,
        flag_result,
        parse_time_control,
        robot_charge_s,
        think_time_s,
    )

    assert parse_time_control("300+3") == TimeControl(300, 3)
    assert parse_time_control("60").pgn() == "60" and TimeControl(300, 3).pgn() == "300+3"
    for bad, why in (
        ("0+0", "more than 0"),
        ("-5+3", "no negative"),
        ("abc", r"not BASE\+INC"),
        ("+3", "increment but no base"),
        ("300+-1", "no negative"),
    ):
        with pytest.raises(ValueError, match=why):
            parse_time_control(bad)
    assert clock_text(3725.9) == "1:02:05" and clock_text(-1) == "0:00:00"
    # The motion counts in robot time, whatever wall time the sim took for it.
    assert robot_charge_s(wall_s=2.0, execute_wall_s=0.5, motion_s=5.0) == 6.5
    # Less time left: less thinking; no time beyond the expected motion: the least.
    plenty = think_time_s(300, 0, 5, cap_s=10)
    short = think_time_s(30, 0, 5, cap_s=10)
    assert plenty > short > MIN_THINK_S == think_time_s(4, 2, 5, cap_s=10)
    assert think_time_s(300, 0, 5, cap_s=0.1) == 0.1
    # FIDE 6.9: lost on time, unless the opponent cannot mate.
    assert flag_result(chess.Board("4k3/8/8/8/8/8/8/Q3K3 b - - 0 1"), chess.BLACK) == (
        "1-0",
        "time_forfeit",
    )
    assert flag_result(chess.Board("4k3/8/8/8/8/8/8/Q3K3 w - - 0 1"), chess.WHITE) == (
        "1/2-1/2",
        "timeout_vs_insufficient_material",
    )


def test_a_flag_that_falls_during_the_motion_ends_the_game_after_the_ply() -> None:
    from services.conductor.clock import Clocks, TimeControl

    for base, falls in ((2.0, True), (600.0, False)):
        game = Game.new()
        clocks = Clocks({"white": TimeControl(base), "black": TimeControl(base)}, {})
        conductor = Conductor(
            game, FakePorts(game, vision_lies=False, board_matches=True), Sides(), clocks=clocks
        )
        row = conductor.play_ply()  # the fake arm moves for 2.5 s of robot time
        assert game.ply == 1 and row.detection_ok  # the board is true: the move stands
        assert row.clock_used_s is not None and row.clock_used_s >= 2.5
        if falls:
            assert row.clock_s == 0.0 and conductor.flag_fell is not None
            assert (conductor.flag_fell.result, conductor.flag_fell.termination) == (
                "0-1",
                "time_forfeit",
            )
            assert (
                conductor.flag_fell.text == "White lost on time (its flag fell during its move a3)"
            )
        else:
            assert conductor.flag_fell is None
            assert row.clock_s == pytest.approx(600 - row.clock_used_s, abs=1e-3)
        assert game.record.clocks_s["white"] == row.clock_s


def test_the_human_prompt_shows_both_clocks_and_a_late_move_is_not_played() -> None:
    from services.conductor.clock import Clocks, TimeControl

    game = Game.new()
    clocks = Clocks({"white": TimeControl(300, 3), "black": TimeControl(60)}, {})
    prompts: list[str] = []

    def typed(board: chess.Board, prompt: str) -> str:
        prompts.append(prompt)
        return "e4"

    conductor = Conductor(
        game,
        FakePorts(game, vision_lies=False, board_matches=True),
        Sides(white="human"),
        hooks=Hooks(human_input=typed),
        clocks=clocks,
    )
    assert conductor.read_human_move() == chess.Move.from_uci("e2e4")
    assert "[clocks: White 0:0" in prompts[0] and ", Black 0:01:00]" in prompts[0]
    conductor._turn_started -= 301  # the human thought past the flag
    with pytest.raises(GameEnd) as ended:
        conductor.read_human_move()
    assert (ended.value.result, ended.value.termination) == ("0-1", "time_forfeit")
    assert game.ply == 0 and game.record.clocks_s["white"] == 0.0


def test_a_ply_completed_on_resume_says_no_detection_ran() -> None:
    from typing import cast

    from services.conductor.adapter import BusPorts
    from services.conductor.console import progress_line
    from services.conductor.recovery import complete_pending

    class NoTruth:
        def truth(self) -> None:
            return None  # a hardware robot, or a failed truth request

    game = Game.new()
    game.record.pending_uci = "e2e4"
    complete_pending(cast(BusPorts, NoTruth()), game)
    row = game.record.plies[-1]
    assert (row.confirmed_by, row.detected_uci, row.detection_ok, row.detection_confidence) == (
        "board_read",
        None,
        None,
        None,
    )
    assert game.ply == 1 and game.record.pending_uci is None
    line = progress_line(row)
    assert "vision ok (board read)" in line and line.endswith("placement n/a")
    assert "0.0 mm" not in line
    again = Game(GameRecord.from_json(game.record.to_json()))  # state.json takes the nulls
    assert again.record.plies[-1].detection_confidence is None


def test_a_robot_short_of_time_thinks_less() -> None:
    from services.conductor.clock import MIN_THINK_S, Clocks, TimeControl

    asked: list[float | None] = []

    class Timed(FakePorts):
        def best_move(
            self, board: chess.Board, color: str, movetime_s: float | None = None
        ) -> BestMoveReply:
            asked.append(movetime_s)
            return super().best_move(board, color)

    for base in (600.0, 30.0, 4.0):
        game = Game.new()
        clocks = Clocks({"white": TimeControl(base), "black": None}, {})
        Conductor(
            game,
            Timed(game, vision_lies=False, board_matches=True),
            Sides(),
            clocks=clocks,
            movetime_s=10.0,
        ).choose_robot_move()
    plenty, short, none_left = asked
    assert plenty is not None and short is not None and none_left is not None
    assert plenty > short > none_left == MIN_THINK_S  # 4 s is less than the motion it expects
    game = Game.new()  # no clock: the game's --movetime (the ports' own)
    Conductor(
        game,
        Timed(game, vision_lies=False, board_matches=True),
        Sides(),
        clocks=Clocks({"white": None, "black": TimeControl(60)}, {}),
    ).choose_robot_move()
    assert asked[-1] is None


def test_a_draw_offered_with_a_move_is_answered_by_the_robot_before_its_reply() -> None:
    for score, accepts in ((0, True), (200, False)):
        game = Game.new()
        taken: list[str] = []
        conductor = Conductor(
            game,
            ScoringPorts(game, score),
            Sides(white="human"),
            hooks=Hooks(human_input=lambda b, p: "offer Nf3", on_accepted=taken.append),
        )
        conductor.play_ply()
        assert conductor.draw_offer == "white" and taken[0].startswith("Nf3")
        if accepts:
            with pytest.raises(GameEnd) as ended:
                conductor.play_ply()
            assert (ended.value.result, ended.value.termination) == ("1/2-1/2", "draw_agreed")
            assert ended.value.text == "draw agreed: White offered, Black accepted"
        else:
            assert conductor.play_ply().move_uci == "g8f6"
            assert conductor.offer_answer == "Black declined the draw offer"
        assert conductor.draw_offer is None


def test_an_offer_needs_a_move_and_a_robot_to_answer_it() -> None:
    game = Game.new()
    typed = iter(["offer", "offer e4", "e4"])
    refusals: list[str] = []
    conductor = Conductor(
        game,
        FakePorts(game, vision_lies=False, board_matches=True),
        Sides(white="human", black="human"),
        hooks=Hooks(human_input=lambda b, p: next(typed), on_prompt_error=refusals.append),
    )
    assert conductor.read_human_move() == chess.Move.from_uci("e2e4")
    assert refusals == [
        "refused: offer a draw with your move: offer MOVE",
        "refused: a draw offer goes to a robot; the other side is human",
    ]


def test_the_page_view_shows_only_the_confirmed_game() -> None:
    from services.conductor.clock import Clocks, TimeControl
    from services.conductor.view import game_view

    game = Game.new(options=GameOptions(white="human", black="robot"))
    for uci in ("f2f3", "e7e5", "g2g4", "d8h4"):
        game.advance(chess.Move.from_uci(uci), by_robot=uci in ("e7e5", "d8h4"))
    clocks = Clocks({"white": TimeControl(300, 2), "black": None}, {"white": 290.0})
    args: dict[str, Any] = {
        "game_id": "g",
        "seq": 3,
        "detail": "",
        "engines": {},
        "clocks": clocks,
        "elapsed_s": 10.0,
        "draw_offer": "",
        "wall_time_s": 0.0,
    }
    waiting = game_view(game, activity="waiting_for_you", **args)
    assert waiting.san_moves == ("f3", "e5", "g4", "Qh4#")
    assert waiting.check_square == "e1" and waiting.last_move_uci == "d8h4"
    assert waiting.legal_moves_uci == ()  # checkmated: nothing to move
    assert waiting.clocks_s == {"white": 280.0} and waiting.clock_running == "white"
    game = Game.new(options=GameOptions(white="human", black="robot"))
    assert len(game_view(game, activity="waiting_for_you", **args).legal_moves_uci) == 20
    moving = game_view(game, activity="moving", **args)
    assert moving.legal_moves_uci == () and moving.fen == chess.STARTING_FEN
    over = game_view(game, activity="over", **args)
    assert over.clock_running is None and over.clocks_s == {"white": 290.0}


class MissedVictim(FakePorts):
    """After 1. e4 d5 the robot plays exd5, and black's d5 pawn stands `off_m` from its
    square's centre, where vision does not measure it: a victim pick grips it only within the
    magnet's grip radius of where it stands. Until one does, a board read shows d5 still
    taken; from read `extra_from` on, also a change on h7. Vision reads the move made."""

    def __init__(self, game: Game, off_m: tuple[float, float], extra_from: int = 99):
        super().__init__(game, vision_lies=False, board_matches=True)
        x, y = g.square_center("d5")
        self.at = (x + off_m[0], y + off_m[1])
        self.picks: list[tuple[float, float]] = []
        self.parts: list[str] = []
        """The part of each plan executed, in order."""
        self.part_of: dict[int, str] = {}
        self.offsets_asked: list[tuple[str, ...] | None] = []
        """Each board read's offsets_of (the victim check measures the victim's alone)."""
        self.gripped = False
        self.reads = 0
        self.extra_from = extra_from

    def plan(self, request: PlanRequest) -> PlanReply:
        if request.part == "victim":
            pick = request.victim_xy_m or g.square_center("d5")
            self.picks.append((pick[0], pick[1]))
            near = math.dist(self.picks[-1], self.at) <= MagnetSpec().grip_radius_m
            self.gripped = self.gripped or near
        reply = super().plan(request)
        self.part_of[id(reply.trajectory)] = request.part
        return reply

    def execute(self, trajectory: ArmTrajectory) -> float:
        self.parts.append(self.part_of[id(trajectory)])
        return super().execute(trajectory)

    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply:
        return DetectMoveReply(move_uci="e4d5", confidence=0.99)

    def read_board(
        self, image: Image, expected_fen: str | None, offsets_of: tuple[str, ...] | None = None
    ) -> ReadBoardReply:
        self.reads += 1
        self.offsets_asked.append(offsets_of)
        wrong: tuple[str, ...] = () if self.gripped else ("d5",)
        if self.reads >= self.extra_from:
            wrong += ("h7",)
        return ReadBoardReply(placement="", matches_expected=not wrong, mismatched_squares=wrong)


def _exd5(ports_of: Any) -> tuple[Game, Any, Conductor]:
    game = Game.new()
    for uci in ("e2e4", "d7d5"):
        game.advance(chess.Move.from_uci(uci), by_robot=True)
    ports = ports_of(game)
    return game, ports, Conductor(game, ports, Sides(pgn_moves=["e2e4", "d7d5", "e4d5"]))


def test_a_capture_is_made_in_two_plans_with_the_victim_seen_gone_between() -> None:
    game, ports, conductor = _exd5(lambda game: MissedVictim(game, (0.003, 0.0)))
    row = conductor.play_ply()
    assert ports.parts == ["victim", "rest"] and ports.picks == [g.square_center("d5")]
    assert ports.reads == 1 and row.faults == () and game.ply == 3
    assert ports.offsets_asked == [("d5",)]
    assert row.timing.victim_check_ms > 0.0


def test_a_victim_the_magnet_missed_is_sought_until_lifted_before_the_rest() -> None:
    game, ports, conductor = _exd5(lambda game: MissedVictim(game, (-0.0095, 0.0095)))
    row = conductor.play_ply()
    x, y = g.square_center("d5")
    assert ports.picks[0] == (x, y) and ports.gripped
    assert ports.parts == ["victim"] * len(ports.picks) + ["rest"]  # the rest only once lifted
    assert len(ports.picks) == 2 + SEARCH_TURNS.index(3)  # 3/8 turn: 135 degrees
    assert row.faults == (
        "repaired: blackpawn4 on d5, captured by e4d5, stayed on its square (missed?); "
        f"lifted to the tray at pick {len(ports.picks)}",
    )
    assert game.ply == 3


def test_a_victim_sought_in_vain_or_a_board_changed_otherwise_stops_before_the_rest() -> None:
    game, ports, conductor = _exd5(lambda game: MissedVictim(game, (0.02, 0.0)))
    with pytest.raises(GameFault, match="victim on d5 was not lifted to the tray in 9 picks"):
        conductor.play_ply()
    assert "rest" not in ports.parts and len(ports.picks) == 1 + len(SEARCH_TURNS)
    assert game.ply == 2 and game.record.pending_uci == "e4d5"

    game, ports, conductor = _exd5(lambda game: MissedVictim(game, (0.02, 0.0), extra_from=3))
    with pytest.raises(GameFault, match="in 3 picks; squares d5, h7 differ"):
        conductor.play_ply()
    assert "rest" not in ports.parts and len(ports.picks) == 3


class HalfCapture(FakePorts):
    """A resume's board after 1. e4 d5 with exd5 pending: each read answers from `shows`, the
    position (a board FEN) the camera sees now, which the rest's execution turns into
    `rest_makes`."""

    def __init__(self, game: Game, shows: str, rest_makes: str):
        super().__init__(game, vision_lies=False, board_matches=True)
        self.shows, self.rest_makes = shows, rest_makes
        self.parts: list[str] = []

    def plan(self, request: PlanRequest) -> PlanReply:
        self.parts.append(request.part)
        return super().plan(request)

    def execute(self, trajectory: ArmTrajectory) -> float:
        self.shows = self.rest_makes
        return super().execute(trajectory)

    def read_board(
        self, image: Image, expected_fen: str | None, offsets_of: tuple[str, ...] | None = None
    ) -> ReadBoardReply:
        want = chess.Board(expected_fen).board_fen() if expected_fen else ""
        wrong = () if want == self.shows else ("d5",)
        return ReadBoardReply(
            placement=self.shows, matches_expected=not wrong, mismatched_squares=wrong
        )


def test_a_resume_finishes_a_capture_only_where_the_board_shows_its_victim_gone() -> None:
    from typing import cast

    from services.conductor.adapter import BusPorts
    from services.conductor.recovery import finish_capture

    def pending(uci: str = "e4d5") -> tuple[Game, chess.Board]:
        game = Game.new()
        for m in ("e2e4", "d7d5"):
            game.advance(chess.Move.from_uci(m), by_robot=True)
        game.record.pending_uci = uci
        after = game.board.copy()
        after.push_uci(uci)
        return game, after

    game, after = pending()
    gone = game.board.copy()
    gone.remove_piece_at(chess.D5)
    ports = HalfCapture(game, gone.board_fen(), after.board_fen())
    assert finish_capture(cast(BusPorts, ports), game, after) and ports.parts == ["rest"]

    ports = HalfCapture(game, game.board.board_fen(), after.board_fen())  # nothing executed
    assert not finish_capture(cast(BusPorts, ports), game, after) and ports.parts == []

    game, after = pending("e4e5")  # not a capture: nothing to finish, whatever the board
    ports = HalfCapture(game, gone.board_fen(), after.board_fen())
    assert not finish_capture(cast(BusPorts, ports), game, after) and ports.parts == []

    game, after = pending()
    ports = HalfCapture(game, gone.board_fen(), gone.board_fen())  # the rest moved nothing
    with pytest.raises(GameFault, match="resume: the rest of e4d5: the camera does not show"):
        finish_capture(cast(BusPorts, ports), game, after)
