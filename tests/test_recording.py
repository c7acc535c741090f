"""The run's recording: streamed live to one sink, replayable into today's vision, and
readable after a SIGKILL of the whole run (real run_all.sh games, real Rerun binaries)."""

from __future__ import annotations

import io
import json
import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import chess.pgn
import cv2
import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import Chunk, RrdReader

from services.common import cell as cellfile
from services.common import recording
from services.recorder.__main__ import rerun_binary
from services.replay import recording_file as replay
from services.vision.learned_core import LearnedCore, intrinsics_for_cell
from tests.conftest import ROOT, free_port

URL_RE = re.compile(r"live stream (rerun\+http://127\.0\.0\.1:\d+/proxy)")


def _start_run_all(out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            str(out),
            "--movetime",
            "0.05",
            *args,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def _read_until(
    proc: subprocess.Popen[str], pattern: re.Pattern[str], timeout_s: float, seen: list[str]
) -> re.Match[str]:
    """Lines of proc's output (appended to `seen`) until one matches; bounded by timeout_s."""
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
            continue
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        match = pattern.search(line)
        if match:
            return match
    raise AssertionError(f"no line matching {pattern.pattern!r} in:\n{''.join(seen)}")


def _entities(path: Path) -> set[str]:
    """Entity paths in a recording file; empty while the file holds no recording yet."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return {c.entity_path for c in RrdReader(str(path)).stream()}
        except ValueError:
            return set()


def _live_entities(path: Path) -> set[str]:
    """Entity paths in a file another process is still writing: empty while it holds no
    recording yet, or while its last frame is half-written (the reader refuses the whole file
    then, so the next look, a moment later, sees it whole)."""
    try:
        return _entities(path) if path.exists() else set()
    except RuntimeError:
        return set()


@pytest.fixture(scope="module")
def recorded_game(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-ply game; while it plays, a second reader connects to the live sink and must see
    camera images arrive (the sink serves viewers as well as writing the file)."""
    out = tmp_path_factory.mktemp("game") / "g"
    proc = _start_run_all(out, "--max-plies", "3")
    seen: list[str] = []
    try:
        url = _read_until(proc, URL_RE, 300, seen).group(1)
        port = int(url.rsplit(":", 1)[1].split("/")[0])
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the sink starts under the supervisor
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        copy = out.parent / "live-copy.rrd"
        reader = subprocess.Popen(
            [
                rerun_binary(),
                "--bind",
                "127.0.0.1",
                "--port",
                str(free_port()),
                "--connect",
                url,
                "--save",
                str(copy),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            # The reader may still be writing what it received when the game ends, so it is
            # given a short grace after the game's end, within the same bound.
            deadline = time.monotonic() + 240
            seen_live: set[str] = set()
            while time.monotonic() < deadline and "/camera/image" not in seen_live:
                if proc.poll() is not None:
                    deadline = min(deadline, time.monotonic() + 30)
                time.sleep(0.5)
                seen_live = _live_entities(copy)
            assert "/camera/image" in seen_live, "the live reader saw no camera image"
        finally:
            reader.terminate()
            reader.wait(timeout=20)
        output, _ = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, "".join(seen) + output
    assert not list(out.glob("rrd")), "no per-process files any more"
    return out


def _pgn_moves(text: str) -> list[str]:
    game = chess.pgn.read_game(io.StringIO(text))
    assert game is not None
    return [m.uci() for m in game.mainline_moves()]


def test_replay_vision_agrees_and_pgn_gives_the_games_moves(recorded_game: Path) -> None:
    rrd = recorded_game / "recording.rrd"
    moves = _pgn_moves((recorded_game / "game.pgn").read_text())
    assert len(moves) == 3
    pgn = recorded_game / "replayed.pgn"
    done = subprocess.run(
        [sys.executable, "-m", "services.cli", "replay", str(rrd), "--pgn", str(pgn), "--vision"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "3/3 plies agree" in done.stdout
    assert _pgn_moves(pgn.read_text()) == moves
    roots = {e.strip("/").split("/")[0] for e in _entities(rrd)}
    assert {"scene", "camera", "motion", "board", "game", "log", "vision"} <= roots


def blueprint_view_names(path: Path) -> list[str]:
    """The named views of every blueprint in a recording or blueprint file."""
    reader = RrdReader(str(path))
    names: list[str] = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            for column in batch.schema.names:
                if column.endswith("ViewBlueprint:display_name"):
                    names += [n for row in batch.column(column).to_pylist() for n in row or []]
    return names


def layout_view_names(tmp: Path) -> list[str]:
    """The view names of recording.default_blueprint(), read back from a file the SDK wrote."""
    path = tmp / "layout.rbl"
    recording.default_blueprint().save(recording.APPLICATION_ID, str(path))
    names = blueprint_view_names(path)
    assert len(names) >= 6
    return names


def test_a_finished_games_recording_passes_rrd_verify_and_holds_its_layout(
    recorded_game: Path,
) -> None:
    """The sink was stopped by its supervisor at the game's end: the file still gets its
    footer and manifest (`rerun rrd verify`, the check of every index a reader relies on),
    keeps every message, and holds the layout, activated, for whoever opens it."""
    rrd = recorded_game / "recording.rrd"
    verify = subprocess.run(
        [rerun_binary(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120
    )
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "verified without error" in verify.stdout + verify.stderr
    assert not list(recorded_game.glob("*.finishing"))  # the rewrite's copy replaced it
    assert sorted(blueprint_view_names(rrd)) == sorted(layout_view_names(recorded_game))
    printed = subprocess.run(
        [rerun_binary(), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120
    )
    assert "make_active: true" in printed.stdout, printed.stdout[-2000:]


def _rows(path: Path, entity: str, column: str) -> list[tuple[int, object]]:
    """(sim time ns, value) of every row of one component of an entity, in time order."""
    out: list[tuple[int, object]] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for chunk in RrdReader(str(path)).stream():
            if chunk.entity_path != entity or chunk.is_static:
                continue
            batch = chunk.to_record_batch()
            if column not in batch.schema.names:
                continue
            stamps = batch.column("sim_time").cast(pa.int64()).to_pylist()
            out.extend(
                (t, v)
                for t, v in zip(stamps, batch.column(column).to_pylist(), strict=True)
                if v is not None
            )
    return sorted(out, key=lambda row: row[0])


def test_the_sims_arm_and_piece_motion_is_in_the_recording_sample_by_sample(
    recorded_game: Path,
) -> None:
    """The sim sends each motion's samples as one batch; the recording still holds one row a
    sample at its own sim time: links, tip, joints and tip speed of each arm, and the carried
    piece lifted off the board."""
    rrd = recorded_game / "recording.rrd"
    plies = json.loads((recorded_game / "report.json").read_text())["plies"]
    for arm, color in (("w", "white"), ("b", "black")):
        links = _rows(rrd, f"/scene/arm/{arm}/links", "LineStrips3D:strips")
        joints = _rows(rrd, f"/motion/{arm}/joints/executed", "Scalars:scalars")
        speeds = _rows(rrd, f"/motion/{arm}/tip_speed/executed", "Scalars:scalars")
        labels = _rows(rrd, f"/scene/arm/{arm}/magnet", "Points3D:labels")
        times = [t for t, _ in links]
        assert times == sorted(set(times)) == [t for t, _ in joints] == [t for t, _ in labels]
        assert [t for t, _ in speeds] == times[1:]
        motion_s = sum(p["timing"]["motion_s"] for p in plies if p["color"] == color)
        assert len(links) > 10 * motion_s, (arm, len(links), motion_s)
        assert all(len(j) == 3 for _, j in joints)  # type: ignore[arg-type]
        carried = {lab[0] for _, lab in labels} - {"on", "off"}  # type: ignore[index]
        moved = {name for p in plies if p["color"] == color for name in p["placement_error_mm"]}
        assert carried == moved, (arm, carried, moved)
        for piece in moved:
            heights = [
                xyz[0][2]  # type: ignore[index]
                for _, xyz in _rows(rrd, f"/scene/pieces/{piece}", "Transform3D:translation")
            ]
            assert max(heights) > 0.01 and heights[-1] < max(heights) - 0.01, (piece, heights)


def _paint_out(after: np.ndarray, before: np.ndarray, fen: str, square: str) -> np.ndarray:
    """The after-image with `square` as the before-image (of `fen`) shows it (the arrived piece
    gone)."""
    core = LearnedCore(intrinsics_for_cell(cellfile.load_cell()))
    assert core.read_board(before, fen).matches  # learns the board and its pose
    outline = core.square_outlines_px()[square]
    mask = np.zeros(after.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(outline[:4] - 0.5).astype(np.int32)], 1)
    painted = after.copy()
    painted[mask == 1] = before[mask == 1]
    return painted


def test_an_altered_after_image_is_a_disagreement_naming_its_ply(
    recorded_game: Path, tmp_path: Path
) -> None:
    rrd = recorded_game / "recording.rrd"
    plies = replay.ply_inputs(*replay.read_recording(rrd))
    target = plies[1]
    assert target.before is not None and target.after is not None
    painted = _paint_out(
        recording.decode_png(target.after.png),
        recording.decode_png(target.before.png),
        target.fen_before,
        target.record.uci[2:4],
    )
    new_png = list(cv2.imencode(".png", painted)[1].tobytes())
    altered = tmp_path / "altered.rrd"
    stream = rr.RecordingStream("chessbot", recording_id="altered")
    stream.save(str(altered))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chunks = list(RrdReader(str(rrd)).stream())
    out = []
    replaced = 0
    for chunk in chunks:
        if chunk.entity_path == "/camera/image":
            batch = chunk.to_record_batch()
            col = batch.schema.names.index("EncodedImage:blob")
            blobs = batch.column(col).to_pylist()
            stamps = batch.column("sim_time").cast(pa.int64()).to_pylist()
            roles = batch.column("role").to_pylist()
            hit = [
                i
                for i, (s, r) in enumerate(zip(stamps, roles, strict=True))
                if s == target.after.stamp_ns and r == ["after"]
            ]
            if hit:
                for i in hit:
                    blobs[i] = [new_png]
                replaced += len(hit)
                batch = batch.set_column(
                    col, batch.schema.field(col), pa.array(blobs, batch.column(col).type)
                )
                out.extend(Chunk.from_record_batch(batch))
                continue
        out.append(chunk)
    assert replaced == 1
    rr.send_chunks(out, recording=stream)
    stream.flush()
    rr.disconnect(recording=stream)
    done = subprocess.run(
        [sys.executable, "-m", "services.replay", str(altered), "--vision"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 1, done.stdout + done.stderr
    assert "2/3 plies agree; disagreement at ply 2" in done.stdout, done.stdout
    row = next(line for line in done.stdout.splitlines() if line.strip().startswith("2 "))
    assert row.rstrip().endswith("NO") and target.record.uci in row


def test_a_run_killed_mid_game_leaves_a_recording_of_the_plies_before(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = _start_run_all(out, "--max-plies", "8")
    seen: list[str] = []
    try:
        _read_until(proc, re.compile(r"^ply\s+3 "), 400, seen)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    printed = [m.group(1) for m in (re.search(r"^ply\s+\d+ .*\((\w+)\)", s) for s in seen) if m]
    assert len(printed) == 3
    moves = replay.moves_in_recording(out / "recording.rrd")
    assert moves[:2] == printed[:2], (moves, printed)
    # The services die of their parent's death (PDEATHSIG, then the guard): give them a
    # bounded while to finish doing so on a loaded machine.
    deadline = time.monotonic() + 30.0
    while True:
        leftovers = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
        if not leftovers.stdout.strip() or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert leftovers.stdout.strip() == ""


def test_the_recording_shows_the_camera_frustum_at_the_cells_pose(recorded_game: Path) -> None:
    """`scene/camera`: a Transform3D at the cell camera's position and a Pinhole of its image
    size and focal length (the paper cell: 1.2 m above the board, 250x250)."""
    from services.common.cell import PAPER_CELL

    found: dict[str, np.ndarray] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for chunk in RrdReader(str(recorded_game / "recording.rrd")).stream():
            if chunk.entity_path != "/scene/camera" or not chunk.is_static:
                continue
            batch = chunk.to_record_batch()
            for name in (
                "Transform3D:translation",
                "Pinhole:resolution",
                "Pinhole:image_from_camera",
            ):
                if name in batch.schema.names:
                    found[name] = np.array(
                        batch.column(name).to_pylist()[-1], dtype=np.float64
                    ).ravel()
    cam = PAPER_CELL.camera
    assert list(found["Transform3D:translation"]) == pytest.approx(list(cam.position_m))
    assert list(found["Pinhole:resolution"]) == pytest.approx([cam.width_px, cam.height_px])
    assert found["Pinhole:image_from_camera"][0] == pytest.approx(cam.focal_px, rel=1e-5)
