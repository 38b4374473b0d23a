"""`d4rt stream`: frames followed while another process writes them, and a killed stream re-run."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from d4rt.atomic import atomic_path, recorded_in
from d4rt.io.sources import FOLLOWS_FROM
from d4rt.stream_outputs import INDEX, read_index, read_stream

FAST = ["--resolution", "8x8", "--device", "cpu", "--quiet"]
#: the ffmpeg of imageio-ffmpeg 0.5-0.7 (4.2, 7.0) cannot open a growing file with -follow; 0.8 on (ffmpeg 9) can
FFMPEG_FOLLOWS = tuple(int(v) for v in __import__("imageio_ffmpeg").__version__.split(".")[:2]) >= FOLLOWS_FROM


def _env():
    return dict(os.environ)  # d4rt as this test imports it: installed, or PYTHONPATH's


def _d4rt(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "d4rt", *map(str, args)], env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def _frames(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (48, 80, 3)).astype(np.uint8)
    return np.stack([np.roll(base, 2 * t, axis=1) for t in range(n)])


def _write_folder(folder: Path, frames: np.ndarray) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for t, frame in enumerate(frames):
        Image.fromarray(frame).save(folder / f"{t:04d}.png")


WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import numpy as np
    from PIL import Image
    import imageio_ffmpeg
    folder, video, n = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (48, 80, 3)).astype(np.uint8)
    out = imageio_ffmpeg.write_frames(video, (80, 48), fps=10, codec="libx264", macro_block_size=1,
                                      output_params=["-tune", "zerolatency", "-f", "mpegts", "-flush_packets", "1"])
    out.send(None)
    for t in range(n):
        frame = np.roll(base, 2 * t, axis=1)
        Image.fromarray(frame).save(folder / f".{t:04d}.png")
        (folder / f".{t:04d}.png").rename(folder / f"{t:04d}.png")
        out.send(frame)
        time.sleep(0.1)
    out.close()
    (folder / "END").touch()
""")


def test_stream_follows_a_folder_and_a_growing_video_file_while_they_are_written(tmp_path):
    folder, video = tmp_path / "frames", tmp_path / "live.ts"
    folder.mkdir()
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(folder), str(video), "24"], env=_env())
    followed = ["from_folder"] + (["from_file"] if FFMPEG_FOLLOWS else [])
    runs = [_d4rt("stream", folder, "-o", tmp_path / "from_folder", "--follow", "--timeout", "20", *FAST)]
    if FFMPEG_FOLLOWS:
        runs.append(_d4rt("stream", video, "-o", tmp_path / "from_file", "--follow", "--timeout", "4", *FAST))
    assert writer.wait(timeout=120) == 0
    for run in runs:
        out, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
    for name in followed:
        index = read_index(tmp_path / name)
        assert index["complete"] and index["frames"] == 24 and index["chunks"] == 2, (name, index)
        rec, _ = read_stream(tmp_path / name)
        assert rec.depth.shape == (24, 8, 8) and np.isfinite(rec.world_to_cam).all()


def test_a_killed_stream_leaves_its_complete_chunks_and_reruns_to_the_uninterrupted_result(tmp_path):
    frames = tmp_path / "frames"
    _write_folder(frames, _frames(20))
    chunks = ["--chunk-length", "8", "--overlap", "2", "--points", "0,10,10;12,40,30"]  # chunks stop at 8, 14, 20
    whole = _d4rt("stream", frames, "-o", tmp_path / "whole", *chunks, *FAST)
    assert whole.wait(timeout=300) == 0, whole.stderr.read()
    killed = tmp_path / "killed"
    run = _d4rt("stream", frames, "-o", killed, "--follow", "--timeout", "60", *chunks, *FAST)
    deadline = time.monotonic() + 240
    while not ((killed / INDEX).is_file() and json.loads((killed / INDEX).read_text())["chunks"] >= 2):
        assert run.poll() is None and time.monotonic() < deadline, "the stream ended before it was killed"
        time.sleep(0.05)
    run.send_signal(signal.SIGKILL)  # waiting for frames that never come: killed mid-stream
    run.wait()
    index = read_index(killed)
    assert not index["complete"]
    partial, _ = read_stream(killed)  # readable up to its last complete chunk
    assert len(partial.world_to_cam) == index["frames"] == 14
    kept = (killed / "chunks" / "chunk_00000.npz").stat().st_mtime_ns
    rerun = _d4rt("stream", frames, "-o", killed, *chunks, *FAST)
    assert rerun.wait(timeout=300) == 0, rerun.stderr.read()
    (got, got_tracks), (want, want_tracks) = read_stream(killed), read_stream(tmp_path / "whole")
    assert got == want and read_index(killed)["complete"]
    assert (killed / "chunks" / "chunk_00000.npz").stat().st_mtime_ns == kept  # went on: chunk 0 not redone
    again = _d4rt("stream", frames, "-o", killed, *chunks, *FAST)
    out, _ = again.communicate(timeout=120)
    assert again.returncode == 0 and "already holds the complete stream" in out
    np.testing.assert_array_equal(got_tracks["tracks"][0], want_tracks["tracks"][0])
    np.testing.assert_array_equal(got_tracks["tracks"][1].points_world, want_tracks["tracks"][1].points_world)
    leftovers = [p for p in killed.rglob("*") if ".partial" in p.name]
    assert not leftovers


def test_an_unfinished_stream_of_a_live_source_is_refused_never_replaced(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with recorded_in(out), atomic_path(out / INDEX) as tmp:  # as a killed live stream left it
        tmp.write_text(json.dumps({"source": "rtsp://camera/live", "live": True, "complete": False}))
    frames = tmp_path / "frames"
    _write_folder(frames, _frames(4))
    run = _d4rt("stream", frames, "-o", out, *FAST)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 1 and "unfinished stream of the live source rtsp://camera/live" in err
    assert json.loads((out / INDEX).read_text())["source"] == "rtsp://camera/live"


def test_stream_refuses_a_file_of_the_users_in_its_way(tmp_path):
    frames = tmp_path / "frames"
    _write_folder(frames, _frames(4))
    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory.txt").write_text("mine")
    run = _d4rt("stream", frames, "-o", out, *FAST)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 1 and "refusing to replace" in err and "trajectory.txt" in err
    assert (out / "trajectory.txt").read_text() == "mine"


@pytest.mark.parametrize("args, match", [(["--timeout", "0"], "timeout"), (["--fps", "-1"], "fps")])
def test_stream_source_options_are_checked(tmp_path, args, match):
    frames = tmp_path / "frames"
    _write_folder(frames, _frames(4))
    run = _d4rt("stream", frames, "-o", tmp_path / "out", *args, *FAST)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 1 and match in err


def test_stream_with_loop_closure_spools_its_frames_and_removes_them_at_the_end(tmp_path):
    frames = tmp_path / "frames"
    _write_folder(frames, _frames(20))
    out = tmp_path / "out"
    run = _d4rt("stream", frames, "-o", out, "--chunk-length", "8", "--overlap", "2", "--loop-closure", *FAST)
    _, err = run.communicate(timeout=300)
    assert run.returncode == 0, err
    index = read_index(out)
    assert index["complete"] and index["chunks"] == 3 and index["frames"] == 20
    assert (out / "frames").is_dir() and not list((out / "frames").iterdir())
    rec, _ = read_stream(out)
    assert len(rec.world_to_cam) == 20 and np.isfinite(rec.world_to_cam).all()


@pytest.mark.parametrize("damage", ["truncated", "foreign"])
def test_a_damaged_state_of_an_unfinished_stream_is_one_line(tmp_path, damage):
    frames = tmp_path / "frames"
    _write_folder(frames, _frames(20))
    out, chunks = tmp_path / "out", ["--chunk-length", "8", "--overlap", "2"]
    first = _d4rt("stream", frames, "-o", out, *chunks, *FAST)
    assert first.wait(timeout=300) == 0, first.stderr.read()
    index = read_index(out)
    with recorded_in(out), atomic_path(out / INDEX) as tmp:  # as if killed before its end
        tmp.write_text(json.dumps(index | {"complete": False}))
    state = out / "state.npz"
    if damage == "truncated":
        state.write_bytes(state.read_bytes()[:100])
    else:
        np.savez(state, something=np.zeros(3))
    run = _d4rt("stream", frames, "-o", out, *chunks, *FAST)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 1 and "state.npz" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1
    assert ("cannot be read" if damage == "truncated" else "lacks chunks") in err
