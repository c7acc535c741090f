"""The solver on the bus: answers SOLVER_BEST_MOVE with the core's reply or an ErrorReply."""

from __future__ import annotations

from schemas.keys import Routes
from schemas.messages import BestMoveReply, BestMoveRequest
from services.common import recording
from services.common.bus import BusOptions, Service
from services.common.refusal import Refused
from services.solver.core import Solver

SERVICE_NAME = "solver"


class SolverService:
    """Binds Solvers to the bus (a default one, and one per side that has its own engine) and
    logs each answer to Rerun."""

    def __init__(
        self, solver: Solver, options: BusOptions, *, side_solvers: dict[str, Solver] | None = None
    ):
        self.solver = solver
        self.side_solvers = dict(side_solvers or {})
        self.service = Service(SERVICE_NAME, options)
        self.service.serve_route_per_cell(
            Routes.SOLVER_BEST_MOVE, recording.per_cell(self.handle_best_move)
        )

    def handle_best_move(self, request: BestMoveRequest) -> BestMoveReply:
        """One best-move request; errors become ErrorReply with the solver's code."""
        recording.set_sim_time(request.stamp_s)
        solver = self.side_solvers.get(request.side_engine or "", self.solver)
        try:
            reply = solver.best_move(request)
        except Refused as exc:
            recording.note(
                SERVICE_NAME, f"refused {request.fen}: {exc.message} ({exc.code})", level="WARN"
            )
            raise
        recording.note(
            SERVICE_NAME,
            f"{request.fen} -> {reply.move.san} ({reply.move.uci}) "
            f"cp={reply.score_cp} mate={reply.mate_in} "
            f"{reply.engine_ms:.0f} ms",
        )
        return reply

    def run(self) -> None:
        """Serve until SIGINT/SIGTERM, then quit the engine and leave the bus."""
        try:
            self.service.run()
        finally:
            for solver in (self.solver, *self.side_solvers.values()):
                solver.close()
            self.service.close()
