"""Best moves from any UCI engine (Stockfish by default), with the facts a physical board needs.

No bus here: `Solver.best_move` takes a BestMoveRequest and returns a BestMoveReply or raises
Refused with a code the adapter turns into an ErrorReply. The engine process is owned by the
Solver; a crashed or hung engine is restarted and the request retried once. Only options the
engine declares are set: a skill level for an engine without `Skill Level` is emulated by
Stockfish's own rule over a MultiPV search, or refused when it has no MultiPV either.
"""

from __future__ import annotations

import logging
import os
import random
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import chess
import chess.engine

from schemas.messages import BestMoveReply, BestMoveRequest
from services.common.chess_moves import anatomy
from services.common.refusal import Refused

log = logging.getLogger("chessbot.solver")
DEBIAN_STOCKFISH = "/usr/games/stockfish"


def find_engine(explicit: str | None = None) -> str:
    """The engine binary: `explicit` (a path, or a name on PATH or in /usr/games), else
    `stockfish` on PATH, else Debian's /usr/games path."""
    if explicit:
        if "/" not in explicit:
            found = shutil.which(explicit, path=f"{os.environ.get('PATH', '')}:/usr/games")
            explicit = found or explicit
        if not (os.path.isfile(explicit) and os.access(explicit, os.X_OK)):
            raise Refused("engine_missing", f"engine {explicit!r} is not an executable file")
        return explicit
    on_path = shutil.which("stockfish")
    if on_path:
        return on_path
    if os.access(DEBIAN_STOCKFISH, os.X_OK):
        return DEBIAN_STOCKFISH
    raise Refused(
        "engine_missing",
        "no Stockfish found: pass --engine, put stockfish on PATH, or install "
        "Debian's stockfish package (/usr/games/stockfish)",
    )


@dataclass(frozen=True)
class SolverConfig:
    """How the engine runs."""

    engine_path: str
    """Stockfish binary."""
    threads: int = 1
    """UCI Threads (1 keeps depth/node searches reproducible)."""
    hash_mb: int = 16
    """UCI Hash."""
    default_movetime_s: float = 0.1
    """Limit when a request sets none."""
    max_search_s: float = 60.0
    """Upper bound on any search; depth/node searches are capped by it so a hang is detected."""
    command_timeout_s: float = 5.0
    """Time the engine may exceed a search's limit before it counts as hung."""


def _weakened(request: BestMoveRequest) -> bool:
    return request.elo is None and request.skill_level is not None and request.skill_level < 20


def _emulate_skill(request: BestMoveRequest, options: Mapping[str, object]) -> bool:
    """The solver draws the weakened move itself: seeded, or the engine has no Skill Level."""
    return _weakened(request) and (request.seed is not None or "Skill Level" not in options)


def history_board(request: BestMoveRequest) -> chess.Board:
    """The position to search, with the game's moves on its stack when the request has them."""
    if request.start_fen is None:
        if request.moves_uci:
            raise Refused("bad_history", "moves_uci given without start_fen")
        try:
            return chess.Board(request.fen)
        except ValueError as exc:
            raise Refused("invalid_fen", f"invalid FEN {request.fen!r}: {exc}") from None
    try:
        board = chess.Board(request.start_fen)
    except ValueError as exc:
        raise Refused("invalid_fen", f"invalid start_fen {request.start_fen!r}: {exc}") from None
    for i, uci in enumerate(request.moves_uci):
        try:
            board.push(board.parse_uci(uci))
        except ValueError:
            raise Refused(
                "bad_history",
                f"moves_uci[{i}] {uci!r} is not legal after "
                f"{' '.join(request.moves_uci[:i]) or 'the start'}",
            ) from None
    if board.fen() != request.fen:
        raise Refused(
            "bad_history", f"start_fen + moves_uci lead to {board.fen()!r}, not fen {request.fen!r}"
        )
    return board


def validate_request(request: BestMoveRequest, config: SolverConfig) -> chess.Board:
    """The position to search, or Refused naming what is wrong with the request."""
    board = history_board(request)
    status = board.status()
    if status != chess.STATUS_VALID:
        problems = [
            flag.name.lower().replace("_", " ")
            for flag in chess.Status
            if flag and flag in status and flag.name
        ]
        raise Refused(
            "impossible_position", f"impossible position {request.fen!r}: {', '.join(problems)}"
        )
    outcome = board.outcome(claim_draw=False)
    if outcome is not None:
        raise Refused(
            "game_over",
            f"the game is already over ({outcome.termination.name.lower()}, "
            f"{outcome.result()}) in {request.fen!r}",
        )
    if request.movetime_s is not None and not 0 < request.movetime_s <= config.max_search_s:
        raise Refused(
            "bad_limit", f"movetime_s {request.movetime_s} must be in (0, {config.max_search_s}]"
        )
    if request.depth is not None and not 1 <= request.depth <= 100:
        raise Refused("bad_limit", f"depth {request.depth} must be in 1..100")
    if request.nodes is not None and request.nodes < 1:
        raise Refused("bad_limit", f"nodes {request.nodes} must be positive")
    if request.skill_level is not None and not 0 <= request.skill_level <= 20:
        raise Refused("bad_strength", f"skill_level {request.skill_level} must be in 0..20")
    if request.elo is not None and not 1350 <= request.elo <= 2850:
        raise Refused("bad_strength", f"elo {request.elo} must be in 1350..2850 (UCI_Elo)")
    return board


def search_limit(request: BestMoveRequest, config: SolverConfig) -> chess.engine.Limit:
    """The UCI limit: the request's time, depth or nodes, always capped in time."""
    if request.movetime_s is not None:
        return chess.engine.Limit(time=request.movetime_s)
    if request.depth is not None or request.nodes is not None:
        return chess.engine.Limit(
            depth=request.depth, nodes=request.nodes, time=config.max_search_s
        )
    return chess.engine.Limit(time=config.default_movetime_s)


def strength_options(
    request: BestMoveRequest, available: Mapping[str, object], name: str
) -> dict[str, str | int | bool]:
    """UCI options for the request's strength, only those the engine declares; full strength
    when the request sets none. Refused when the engine cannot give what is asked."""
    if request.elo is not None:
        if "UCI_Elo" not in available or "UCI_LimitStrength" not in available:
            raise Refused(
                "bad_strength",
                f"engine {name} has no UCI_Elo option: an Elo "
                "limit cannot be set (use a skill level)",
            )
        return _present(
            {"UCI_LimitStrength": True, "UCI_Elo": request.elo, "Skill Level": 20}, available
        )
    if _weakened(request) and "Skill Level" not in available and "MultiPV" not in available:
        raise Refused(
            "bad_strength",
            f"engine {name} has neither a Skill Level nor a MultiPV option: it cannot be weakened",
        )
    if _emulate_skill(request, available):
        return _present({"UCI_LimitStrength": False, "Skill Level": 20}, available)
    level = 20 if request.skill_level is None else request.skill_level
    return _present({"UCI_LimitStrength": False, "Skill Level": level}, available)


def _present(
    options: dict[str, str | int | bool], available: Mapping[str, object]
) -> dict[str, str | int | bool]:
    return {k: v for k, v in options.items() if k in available}


SKILL_MULTIPV = 4
"""Candidate moves a weakened side chooses among (Stockfish uses at least 4 with Skill Level)."""
NORMALIZE_TO_PAWN_VALUE = 361
"""Stockfish 15.1 reports `cp = internal * 100 / 361` (uci.h); its Skill rule works on internal
values, so the emulation converts the reported centipawns back."""
PAWN_VALUE_MG = 126
"""Stockfish 15.1's PawnValueMg (types.h): the cap on the spread of the candidates' scores."""
VALUE_MATE = 32000


def skill_depth(level: int) -> int:
    """The iteration whose scores Stockfish's Skill Level picks from: `1 + level`
    (search.cpp, `Skill::time_to_pick`); a search that stops sooner picks from what it has."""
    return 1 + level


def internal_value(score: chess.engine.Score) -> int:
    """A UCI score in Stockfish 15.1's internal units (mates as VALUE_MATE less the plies)."""
    mate = score.mate()
    if mate is not None:
        plies = 2 * mate - 1 if mate > 0 else -2 * mate
        return VALUE_MATE - plies if mate > 0 else -VALUE_MATE + plies
    return (score.score() or 0) * NORMALIZE_TO_PAWN_VALUE // 100


def skill_pick(values: list[int], level: int, draws: list[int]) -> int:
    """Index of the move a weakened engine plays, by Stockfish 15.1's Skill Level rule
    (search.cpp, Skill::pick_best) with the random draws supplied: each candidate's score gets
    a deterministic push, bigger for weaker levels, and a random one; the highest total wins.

    `values` are the candidates' scores in Stockfish's internal units (`internal_value`), best
    first; `draws` one random integer per candidate.
    """
    weakness = 120 - 2 * level
    top = values[0]
    delta = min(top - values[-1], PAWN_VALUE_MG)
    best, best_total = 0, None
    for i, score in enumerate(values):
        push = (weakness * (top - score) + delta * (draws[i] % weakness)) // 128
        if best_total is None or score + push >= best_total:
            best, best_total = i, score + push
    return best


def skill_limit(limit: chess.engine.Limit, level: int) -> chess.engine.Limit:
    """The request's limit, stopped at the depth Stockfish picks a `level` move from: deeper
    iterations would only make the emulated side stronger than Stockfish at that level."""
    depth = skill_depth(level) if limit.depth is None else min(limit.depth, skill_depth(level))
    return chess.engine.Limit(time=limit.time, depth=depth, nodes=limit.nodes)


EngineFactory = Callable[[SolverConfig], chess.engine.SimpleEngine]


def open_engine(config: SolverConfig) -> chess.engine.SimpleEngine:
    """Start the engine and set threads and hash, where it has those options."""
    engine = chess.engine.SimpleEngine.popen_uci(
        config.engine_path, timeout=config.command_timeout_s
    )
    engine.configure(_present({"Threads": config.threads, "Hash": config.hash_mb}, engine.options))
    return engine


class Solver:
    """Owns one engine process; answers best-move requests; restarts the engine when it dies."""

    def __init__(self, config: SolverConfig, factory: EngineFactory = open_engine):
        self.config = config
        self._factory = factory
        self._engine: chess.engine.SimpleEngine | None = None
        self.restarts = 0
        """How often the engine had to be restarted."""

    def __enter__(self) -> Solver:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def engine_pid(self) -> int | None:
        """PID of the running engine process (None before the first request)."""
        if self._engine is None:
            return None
        transport = getattr(self._engine.protocol, "transport", None)
        pid = transport.get_pid() if transport is not None else None
        return int(pid) if pid is not None else None

    def engine(self) -> chess.engine.SimpleEngine:
        """The running engine, started on first use."""
        if self._engine is None:
            try:
                self._engine = self._factory(self.config)
            except (OSError, chess.engine.EngineError, TimeoutError) as exc:
                raise Refused(
                    "engine_failed", f"cannot start engine {self.config.engine_path}: {exc}"
                ) from None
        return self._engine

    def best_move(self, request: BestMoveRequest) -> BestMoveReply:
        """Search the request's position; retry once on a fresh engine if the engine fails."""
        board = validate_request(request, self.config)
        limit = search_limit(request, self.config)
        last_error = ""
        for attempt in (1, 2):
            engine = self.engine()
            started = time.perf_counter()
            try:
                name = str(engine.id.get("name", self.config.engine_path))
                available = engine.options
                options = strength_options(request, available, name)
                emulated = _emulate_skill(request, available)
                if emulated:
                    result = self._seeded_skill_play(engine, board, limit, request, options)
                else:
                    result = engine.play(
                        board,
                        limit,
                        info=chess.engine.INFO_SCORE | chess.engine.INFO_PV,
                        options=options,
                    )
            except (
                chess.engine.EngineError,
                chess.engine.EngineTerminatedError,
                TimeoutError,
            ) as exc:
                last_error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                log.warning("engine failed on attempt %d (%s); restarting", attempt, last_error)
                self._restart()
                continue
            engine_ms = (time.perf_counter() - started) * 1000.0
            if result.move is None:
                raise Refused("no_move", f"engine returned no move for {request.fen!r}")
            return _reply(board, result, engine_ms, name, emulated)
        raise Refused(
            "engine_failed",
            f"engine failed twice on {request.fen!r} (last: {last_error}); "
            "it was restarted and will be used for the next request",
        )

    def _seeded_skill_play(
        self,
        engine: chess.engine.SimpleEngine,
        board: chess.Board,
        limit: chess.engine.Limit,
        request: BestMoveRequest,
        options: dict[str, str | int | bool],
    ) -> chess.engine.PlayResult:
        """A weakened move whose random part comes from the request's seed (0 without one):
        a MultiPV search to the depth Stockfish would pick at (`skill_limit`), then
        skill_pick over the candidates."""
        # A new game object makes python-chess send ucinewgame (a clean hash): with a depth
        # or node limit and one thread, the same position then gives the same candidates.
        assert request.skill_level is not None
        infos = engine.analyse(
            board,
            skill_limit(limit, request.skill_level),
            multipv=SKILL_MULTIPV,
            game=object(),
            options=options,
        )
        candidates = [i for i in infos if i.get("pv") and i.get("score") is not None]
        values = [internal_value(i["score"].relative) for i in candidates]
        rng = random.Random(f"{request.seed or 0}:{board.fen()}")
        draws = [rng.getrandbits(32) for _ in candidates]
        chosen = candidates[skill_pick(values, request.skill_level, draws)]
        return chess.engine.PlayResult(chosen["pv"][0], None, chosen)

    def _restart(self) -> None:
        """Kill the engine process (it may be wedged, so no polite quit) and forget it."""
        self.restarts += 1
        engine, self._engine = self._engine, None
        if engine is None:
            return
        transport = getattr(engine.protocol, "transport", None)
        if transport is not None:
            try:
                transport.kill()
            except (ProcessLookupError, OSError, RuntimeError):
                log.debug("engine process already gone")
        try:
            engine.close()
        except Exception:  # the event loop may already be dead; nothing left to release
            log.debug("closing the failed engine raised", exc_info=True)

    def close(self) -> None:
        """Quit the engine."""
        if self._engine is not None:
            try:
                self._engine.quit()
            except (chess.engine.EngineError, chess.engine.EngineTerminatedError, TimeoutError):
                self._engine.close()
            self._engine = None


def _reply(
    board: chess.Board,
    result: chess.engine.PlayResult,
    engine_ms: float,
    engine_name: str,
    skill_emulated: bool,
) -> BestMoveReply:
    assert result.move is not None
    score = result.info.get("score")
    score_cp = mate_in = None
    if score is not None:
        pov = score.relative
        mate_in = pov.mate()
        score_cp = None if mate_in is not None else pov.score()
    pv = [m.uci() for m in result.info.get("pv", [])] or [result.move.uci()]
    if pv[0] != result.move.uci():
        pv = [result.move.uci()]
    return BestMoveReply(
        move=anatomy(board, result.move),
        score_cp=score_cp,
        mate_in=mate_in,
        pv_uci=tuple(pv),
        engine_ms=engine_ms,
        engine_name=engine_name,
        skill_emulated=skill_emulated,
    )
