"""The d4rt command end to end: exit codes, every output written and read back."""

import json

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from d4rt.cli import main
from d4rt.data.synthetic import SyntheticConfig, generate
from d4rt.io.export import load_reconstruction, read_ply
from shared_paths import SHARED


@pytest.fixture(scope="module")
def video_dir(tmp_path_factory):
    clip = generate(SyntheticConfig(num_frames=6, height=24, width=32, num_tracks=0), seed=1)
    folder = tmp_path_factory.mktemp("frames")
    for t, frame in enumerate(clip.video):
        iio.imwrite(folder / f"frame_{t:03d}.png", frame)
    return folder


def test_reconstruct_writes_every_output(tmp_path, checkpoint, video_dir):
    out = tmp_path / "out"
    assert main(["reconstruct", str(video_dir), "-o", str(out), "--model", str(checkpoint),
                 "--track-grid", "4", "--quiet"]) == 0
    rec = load_reconstruction(out / "reconstruction.npz")
    assert rec.depth.shape == (6, 24, 32) and rec.video_size == (24, 32)
    ply = read_ply(out / "points.ply")
    assert len(ply["x"]) > 0 and "confidence" in ply
    assert {p.name for p in (out / "colmap").iterdir()} == {"cameras.txt", "images.txt", "points3D.txt", "images"}
    # one image per camera COLMAP gets (those the pipeline could fit: camera_ok)
    ok_frames = {f"frame_{t:05d}.png" for t in np.flatnonzero(rec.camera_ok)}
    assert ok_frames and {p.name for p in (out / "colmap" / "images").glob("frame_*.png")} == ok_frames
    assert len(list((out / "depth").glob("depth_*.png"))) == 6
    assert len(list(iio.imiter(out / "depth.mp4"))) == 6
    assert iio.imread(out / "trajectory.png").ndim == 3
    with np.load(out / "tracks.npz") as z:
        assert z["points_world"].shape == (16, 6, 3)
    assert len((out / "tracks.csv").read_text().splitlines()) == 1 + 16 * 6
    assert len(list(iio.imiter(out / "tracks.mp4"))) == 6
    assert not list(out.rglob("*.partial*"))
    # re-export
    assert main(["export", str(out), "--format", "ply", "--to", str(tmp_path / "x.ply"), "--quantile", "0.5"]) == 0
    assert len(read_ply(tmp_path / "x.ply")["x"]) < len(ply["x"])
    assert main(["export", str(out), "--format", "colmap", "--to", str(tmp_path / "colmap2")]) == 0


def test_track_points_and_all(tmp_path, checkpoint, video_dir, capsys):
    out = tmp_path / "t"
    assert main(["track", str(video_dir), "-o", str(out), "--model", str(checkpoint), "--quiet",
                 "--points", "0,3.5,4.5;5,30,20"]) == 0
    with np.load(out / "tracks.npz") as z:
        assert z["points_cam"].shape == (2, 6, 3)
    dense = tmp_path / "d"
    assert main(["track", str(video_dir), "-o", str(dense), "--model", str(checkpoint), "--quiet",
                 "--all", "--grid", "6x8"]) == 0
    assert "coverage=1" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["reconstruct", "/no/such/video.mp4", "-o", "x"], "no such video"),
    (["track", "VIDEO", "-o", "x", "--points", "0,1e6,3"], "inside the frame"),
    (["track", "VIDEO", "-o", "x", "--points", "9,1,3"], "frame indices"),
    (["export", "/no/such/folder", "--format", "ply"], "no reconstruction"),
    (["reconstruct", "VIDEO", "-o", "x", "--model", "/no/such/ckpt"], "/no/such/ckpt"),
    (["reconstruct", "VIDEO", "-o", "x", "--chunk-length", "3"], "chunk_length"),
    (["reconstruct", "VIDEO", "-o", "x", "--device", "tpu"], "device must be"),
    (["reconstruct", "VIDEO", "-o", "x", "--resolution", "999x999"], "larger than the video"),
    (["reconstruct", "CORRUPT", "-o", "x"], "not a readable video file"),
    (["reconstruct", "EMPTY", "-o", "x"], "the file is empty"),
    pytest.param(["reconstruct", "VIDEO", "-o", "x", "--device", "cuda"], "CUDA is not available",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is here")),
])
def test_errors_exit_non_zero_with_one_line(argv, message, video_dir, tmp_path, capsys, checkpoint):
    """Bad input fails fast (before any reconstruction) with one clear line."""
    (tmp_path / "corrupt.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 4)
    (tmp_path / "empty.mp4").write_bytes(b"")
    named = {"VIDEO": str(video_dir), "CORRUPT": str(tmp_path / "corrupt.mp4"),
             "EMPTY": str(tmp_path / "empty.mp4"), "x": str(tmp_path / "x")}
    argv = [named.get(a, a) for a in argv]
    if "--model" not in argv and argv[0] != "export":
        argv += ["--model", str(checkpoint)]
    assert main(argv) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("d4rt: error:") and message in err[0]


@pytest.mark.parametrize("argv", [["track", "v", "-o", "x"], ["track", "v", "-o", "x", "--all", "--points", "0,1,1"],
                                  ["reconstruct", "v", "-o", "x", "--track-grid", "0"],
                                  ["reconstruct", "v", "-o", "x", "--outputs", "depth,colour"],
                                  ["reconstruct", "v", "-o", "x", "--resolution", "full"]])
def test_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2 and "error:" in capsys.readouterr().err


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for command in ("reconstruct", "track", "demo", "export", "eval", "train", "convert"):
        assert command in text


def test_eval_synthetic_with_baseline(tmp_path, capsys):
    assert main(["eval", "--benchmark", "synthetic", "--model", "baseline", "--max-clips", "1",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    results = json.loads((tmp_path / "synthetic.json").read_text())
    assert results["method"] == "baseline"


@pytest.mark.skipif(not (SHARED / "data" / "videos" / "house.mp4").exists(), reason="../shared/data/videos absent")
def test_real_video(tmp_path, checkpoint):
    out = tmp_path / "house"
    assert main(["reconstruct", str(SHARED / "data" / "videos" / "house.mp4"), "-o", str(out),
                 "--model", str(checkpoint), "--resolution", "48x84", "--quiet", "--track-grid", "4"]) == 0
    rec = load_reconstruction(out / "reconstruction.npz")
    assert rec.video_size == (384, 672) and rec.depth.shape[1:] == (48, 84)
    assert np.isfinite(rec.points).all() and rec.intrinsics[0, 0, 2] == 336
