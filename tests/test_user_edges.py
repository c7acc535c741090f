"""What a user meets first, through deploy/run_all.sh: human play on standard input, a second
UCI engine, the PGN other chess programs read (checked by pgn-extract too), paths and option
checks that refuse in one line before anything starts."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
from pathlib import Path

import chess
import chess.pgn
import pytest

from tests.conftest import ROOT, free_port

RUN_ALL = str(ROOT / "deploy" / "run_all.sh")
PGN_EXTRACT = shutil.which("pgn-extract") or "/usr/games/pgn-extract"
TOGA = shutil.which("toga2") or "/usr/games/toga2"


def run_all(
    cwd: Path, *args: str, stdin: str | bytes = "", timeout_s: float = 300
) -> subprocess.CompletedProcess[str]:
    run = subprocess.run(
        ["bash", RUN_ALL, "--bus", f"tcp/127.0.0.1:{free_port()}", *args],
        cwd=cwd,
        input=stdin.encode() if isinstance(stdin, str) else stdin,
        capture_output=True,
        timeout=timeout_s,
    )
    return subprocess.CompletedProcess(
        run.args,
        run.returncode,
        run.stdout.decode(errors="replace"),
        run.stderr.decode(errors="replace"),
    )


def read_pgn(path: Path) -> chess.pgn.Game:
    """The game, read by python-chess and by pgn-extract, which must agree on its moves."""
    game = chess.pgn.read_game(io.StringIO(path.read_text()))
    assert game is not None and not game.errors
    extract = subprocess.run(
        [PGN_EXTRACT, "-Wuci", str(path)], capture_output=True, text=True, timeout=30
    )
    assert extract.returncode == 0 and "1 game matched out of 1" in extract.stderr, extract
    moves = [m.uci() for m in game.mainline_moves()]
    assert extract.stdout.split("\n\n", 1)[1].split()[:-1] == moves
    assert all(len(line) <= 80 for line in path.read_text().splitlines())
    return game


def test_human_black_sees_the_board_is_refused_and_claims_a_threefold_draw(tmp_path: Path) -> None:
    # Robot white replays a knight dance from a PGN; the human (black) answers it, tries every
    # kind of bad input first, and claims the draw once the position occurs a third time.
    (tmp_path / "dance.pgn").write_text("1. Nf3 Nf6 2. Ng1 Ng8 3. Nf3 Nf6 4. Ng1 Ng8 5. Nf3 *\n")
    typed = [
        "",
        "help",
        "--",
        "0000",
        "Z0",
        "@@@@",
        "e2e4",
        "Ke2",
        "draw",
        "resign please",
        "Nf6",
        "Ng8",
        "g8f6",
        "Ng8",
        "draw",
    ]
    run = run_all(
        tmp_path,
        "--black",
        "human",
        "--pgn-in",
        "dance.pgn",
        "--out",
        "game",
        stdin=b"\xff\xfe\n" + ("\n".join(typed) + "\n").encode(),
    )
    assert run.returncode == 0, run.stdout + run.stderr
    out = run.stdout
    for bad in ("--", "0000", "Z0", "@@@@"):
        assert f"refused: {bad} is a null move" in out
    assert "refused: e2e4 is not legal here" in out and "refused: empty input" in out
    assert "refused: cannot read '\ufffd\ufffd' as a move" in out  # bytes that are not UTF-8
    assert "refused: no draw to claim: this position has occurred 1 time(s)" in out
    assert "draw MOVE" in out and "legal moves: Na6 Nc6 Nf6 Nh6" in out  # help
    # Black's view: rank 1 on top, file h on the left, with the last move.
    assert "1 ♖ · ♗ ♔ ♕ ♗ ♘ ♖" in out and "  h g f e d c b a" in out
    assert "last move: White Nf3 (g1f3)" in out
    game_dir = tmp_path / "game"  # relative to the caller's directory
    game = read_pgn(game_dir / "game.pgn")
    assert game.headers["Result"] == "1/2-1/2" and game.headers["PlyCount"] == "9"
    assert game.headers["Termination"] == "normal"  # the standard's value; the detail:
    assert game.end().comments[-1] == "draw claimed by Black: threefold repetition"
    assert game.headers["Black"] == "Human" and game.headers["WhiteType"] == "program"
    assert game.headers["Site"] == "ChessBot MuJoCo sim"
    report = json.loads((game_dir / "report.json").read_text())
    assert report["termination"] == "threefold_repetition" and len(report["plies"]) == 9
    assert all(
        p["confirmed_by"] == "detection" and p["detected_uci"] == p["move_uci"]
        for p in report["plies"]
    )


def test_human_resigns_and_a_drawn_pgn_in_game_keeps_its_result(tmp_path: Path) -> None:
    resigned = run_all(tmp_path, "--white", "human", "--out", "resigned", stdin="resign\n")
    assert resigned.returncode == 0, resigned.stdout + resigned.stderr
    game = read_pgn(tmp_path / "resigned" / "game.pgn")
    assert game.headers["Result"] == "0-1" and game.headers["Termination"] == "normal"
    assert game.end().comments[-1] == "White resigned"
    assert game.headers["PlyCount"] == "0"

    (tmp_path / "drawn.pgn").write_text(
        '[Result "1/2-1/2"]\n[Termination "agreed"]\n\n1. e4 e5 1/2-1/2\n'
    )
    replayed = run_all(tmp_path, "--pgn-in", "drawn.pgn", "--out", "replayed")
    assert replayed.returncode == 0, replayed.stdout + replayed.stderr
    game = read_pgn(tmp_path / "replayed" / "game.pgn")
    assert game.headers["Result"] == "1/2-1/2" and game.headers["PlyCount"] == "2"
    assert game.headers["Termination"] == "normal"
    assert game.end().comments[-1] == "the --pgn-in game ended here: agreed (1/2-1/2)"
    report = json.loads((tmp_path / "replayed" / "report.json").read_text())
    assert report["result"] == "1/2-1/2" and report["termination"] == "pgn_end"


def test_toga_against_stockfish_plays_a_whole_game(tmp_path: Path) -> None:
    # A late position (K+R vs K, black to move) so that the whole game is a few plies.
    run = run_all(
        tmp_path,
        "--engine-white",
        "toga2",
        "--skill-black",
        "5",
        "--movetime",
        "0.05",
        "--max-plies",
        "40",
        "--start-fen",
        "5k2/8/5K2/8/8/8/8/1R6 b - - 0 1",
        "--out",
        "match",
    )
    assert run.returncode == 0, run.stdout + run.stderr
    game = read_pgn(tmp_path / "match" / "game.pgn")
    assert game.headers["White"] == "ChessBot robot (Toga II 3.0, full strength)"
    # Seeded: the solver draws Stockfish's own Skill rule itself, and says so.
    assert game.headers["Black"] == "ChessBot robot (Stockfish 15.1, skill 5 emulated)"
    assert game.headers["Result"] == "1-0"
    assert game.headers["Termination"] == "normal"
    assert game.end().comments[-1] == "Black checkmated"
    assert game.headers["FEN"] == "5k2/8/5K2/8/8/8/8/1R6 b - - 0 1"
    assert game.end().board().is_checkmate()


def test_toga_plays_a_whole_game_against_itself_with_an_emulated_skill(tmp_path: Path) -> None:
    run = run_all(
        tmp_path,
        "--engine",
        "toga2",
        "--skill-black",
        "5",
        "--movetime",
        "0.05",
        "--max-plies",
        "40",
        "--start-fen",
        "k7/8/2K5/8/8/8/8/1Q6 b - - 0 1",
        "--out",
        "toga",
    )
    assert run.returncode == 0, run.stdout + run.stderr
    game = read_pgn(tmp_path / "toga" / "game.pgn")
    assert game.headers["White"] == "ChessBot robot (Toga II 3.0, full strength)"
    assert game.headers["Black"] == "ChessBot robot (Toga II 3.0, skill 5 emulated)"
    assert game.headers["Termination"] == "normal" and game.headers["Result"] == "1-0"
    assert game.end().comments[-1] == "Black checkmated"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--bus", "foo"], "--bus 'foo' is not an endpoint like tcp/127.0.0.1:7447"),
        (["--bus", "tcp/127.0.0.1:99999"], "port 1..65535"),
        (["--resume", "nowhere"], "--resume {cwd}/nowhere: no such directory"),
        (
            ["--resume", "junk"],
            "junk/state.json is not a valid game state: game_record: payload is not a JSON object",
        ),
        (["--out", "taken"], "--out {cwd}/taken already exists: continue that game with --resume"),
        (["--pgn-in", "missing.pgn"], "cannot read --pgn-in {cwd}/missing.pgn"),
        (["--zenoh-config", "list.json5"], "list.json5: not a JSON5 object"),
        (["--skill-white", "21"], "--skill-white 21 must be in 0..20"),
        (["--engine-black", "no-such-engine"], "engine no-such-engine: not found"),
        (["--seed", "many"], "argument --seed: invalid int value: 'many'"),
        (["--white", "alien"], "argument --white: invalid choice: 'alien'"),
    ],
)
def test_bad_options_are_one_line_and_exit_2_before_anything_starts(
    tmp_path: Path, args: list[str], message: str
) -> None:
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "state.json").write_text("[]")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "game.pgn").write_text("kept")
    (tmp_path / "list.json5").write_text("[]")
    before = sorted(p.name for p in tmp_path.iterdir())
    run = subprocess.run(
        ["bash", RUN_ALL, *args], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 2, run.stdout + run.stderr
    lines = [line for line in run.stderr.splitlines() if not line.startswith("setup:")]
    assert len(lines) == 1 and message.format(cwd=tmp_path) in lines[0], run.stderr
    assert "Traceback" not in run.stderr and run.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing made, nothing lost
    assert (tmp_path / "taken" / "game.pgn").read_text() == "kept"


def test_help_prints_without_set_up(tmp_path: Path) -> None:
    # A copy of the script in a tree with no .venv and no setup.sh: --help must not need them.
    (tmp_path / "deploy").mkdir()
    shutil.copy(RUN_ALL, tmp_path / "deploy" / "run_all.sh")
    run = subprocess.run(
        ["bash", "deploy/run_all.sh", "--help"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert run.returncode == 0 and "--white human" in run.stdout, run.stderr
    assert run.stderr == "" and sorted(p.name for p in tmp_path.iterdir()) == ["deploy"]


def test_runs_started_at_once_get_their_own_default_directories(tmp_path: Path) -> None:
    runs = [
        subprocess.Popen(
            ["bash", RUN_ALL, "--bus", f"tcp/127.0.0.1:{free_port()}", "--max-plies", "0"],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for _ in range(2)
    ]
    outputs = [run.communicate(timeout=300)[0] for run in runs]
    dirs = [
        Path(line.split(": ", 1)[1])
        for out in outputs
        for line in out.splitlines()
        if line.startswith("game directory: ")
    ]
    try:
        assert all(run.returncode == 0 for run in runs), outputs
        assert len(dirs) == 2 and dirs[0] != dirs[1], outputs
        assert all(d.parent == ROOT / "games" for d in dirs)
        for d in dirs:
            report = json.loads((d / "report.json").read_text())
            assert report["termination"] == "max_plies" and report["plies"] == []
    finally:
        for d in dirs:
            if d.parent == ROOT / "games":
                shutil.rmtree(d, ignore_errors=True)
