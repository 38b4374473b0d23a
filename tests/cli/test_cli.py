"""The d4rt command end to end: exit codes, every output written and read back."""

import json
import re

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


def test_reconstruct_writes_every_output(tmp_path, checkpoint, video_dir, capsys):
    out = tmp_path / "out"
    assert main(["reconstruct", str(video_dir), "-o", str(out), "--model", str(checkpoint),
                 "--track-grid", "4", "--precision", "fp32"]) == 0
    assert "d4rt: precision fp32 (asked for)" in capsys.readouterr().err.splitlines()  # not under --quiet
    rec = load_reconstruction(out / "reconstruction.npz")
    assert rec.depth.shape == (6, 24, 32) and rec.video_size == (24, 32) and rec.metadata["precision"] == "fp32"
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
        # each track is at its query point on its query frame
        np.testing.assert_array_equal(z["uv_px"][[0, 1], [0, 5]], [[3.5, 4.5], [30, 20]])
    for name in ("tracks.csv", "tracks.mp4"):
        assert (out / name).is_file(), name


def test_track_all_writes_what_points_writes_with_one_bar_per_stage(tmp_path, checkpoint, video_dir, capsys,
                                                                    monkeypatch):
    """`d4rt track --all`: tracks.npz, .csv and the overlay video as for --points; with
    progress on, each stage (cameras, dense tracking) draws one bar that reaches 100 % at most
    once, and the decodes inside dense tracking draw none of their own."""
    from d4rt import outputs
    from d4rt.pipeline import decoding

    monkeypatch.setattr(decoding, "STREAM_STEP", 64)  # every decode here is big enough for a bar
    dense = tmp_path / "d"
    assert main(["track", str(video_dir), "-o", str(dense), "--model", str(checkpoint),
                 "--all", "--grid", "6x8"]) == 0
    captured = capsys.readouterr()
    assert "coverage=1" in captured.out
    with np.load(dense / "tracks.npz") as z:
        rows = z["visibility"].size
        n, t = np.arange(len(z["queries"])), z["queries"][:, 0].astype(int)
        np.testing.assert_array_equal(z["uv_px"][n, t], z["queries"][:, 1:].astype(np.float32))
    assert len((dense / "tracks.csv").read_text().splitlines()) == 1 + rows
    assert len(list(iio.imiter(dense / "tracks.mp4"))) == 6
    bars = re.findall(r"(?:^|[\r\n])([a-z][a-z ()0-9]*): +(\d+)%\|", captured.err)
    assert {name for name, _ in bars} == {"cameras", "dense tracking"}, bars
    for name in ("cameras", "dense tracking"):
        assert [p for n, p in bars if n == name].count("0") == 1
        assert [p for n, p in bars if n == name].count("100") <= 1
    monkeypatch.setattr(outputs, "MAX_CSV_ROWS", rows - 1)
    assert main(["track", str(video_dir), "-o", str(dense), "--model", str(checkpoint), "--quiet",
                 "--all", "--grid", "6x8"]) == 0
    assert "tracks.csv skipped" in capsys.readouterr().out and not (dense / "tracks.csv").exists()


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


def test_flags_build_the_options():
    """`d4rt reconstruct` / `d4rt track` flags become one d4rt.Options (the model keeps the
    device --device loaded it on); a bad combination is a one-line error."""
    from d4rt.cli import build_parser, reconstruct_options, result_options
    from d4rt.pipeline.options import Options

    args = build_parser().parse_args(["reconstruct", "v", "-o", "x", "--resolution", "6x8", "--outputs", "points",
                                      "--fp32", "--quiet", "--reference", "2", "--chunk-length", "8",
                                      "--separate-focals", "--stride", "2", "--device", "cpu",
                                      "--patches", "input", "--camera-model", "fisheye", "--lens", "per_frame"])
    assert reconstruct_options(args) == Options(resolution=(6, 8), outputs=("points",), autocast=False,
                                                progress=False, reference=2, chunk_length=8, square_pixels=False,
                                                stride=2, patches="input", camera_model="fisheye", lens="per_frame")
    assert result_options(args)["lens"] == "per_frame"
    assert reconstruct_options(build_parser().parse_args(["reconstruct", "v", "-o", "x"])).lens == "shared"
    assert reconstruct_options(args, maps=False).maps is False
    assert main(["reconstruct", "v", "-o", "x", "--chunk-length", "4", "--overlap", "4"]) == 1


def test_known_intrinsics_flag(tmp_path, checkpoint, video_dir, capsys):
    """--intrinsics fx,fy,cx,cy or a file of one K per frame: the cameras keep it, the
    record says it was given, and a run with other intrinsics is another result."""
    from d4rt.cli import build_parser, reconstruct_options, result_options

    parse = build_parser().parse_args
    rows = np.array([[30.0 + t, 31.0, 16.5, 12.0] for t in range(6)])
    np.savetxt(tmp_path / "k.txt", rows)
    np.save(tmp_path / "k.npy", np.stack([[[r[0], 0, r[2]], [0, r[1], r[3]], [0, 0, 1]] for r in rows]))
    for given in (str(tmp_path / "k.txt"), str(tmp_path / "k.npy")):
        options = reconstruct_options(parse(["reconstruct", "v", "-o", "x", "--intrinsics", given]))
        assert options.intrinsics == tuple(map(tuple, rows))
    args = parse(["reconstruct", "v", "-o", "x", "--intrinsics", "30,31,16.5,12"])
    assert result_options(args)["intrinsics"] == [[30.0, 31.0, 16.5, 12.0]]
    out = tmp_path / "out"
    assert main(["reconstruct", str(video_dir), "-o", str(out), "--model", str(checkpoint), "--quiet",
                 "--track-grid", "2", "--intrinsics", str(tmp_path / "k.txt")]) == 0
    rec = load_reconstruction(out / "reconstruction.npz")
    np.testing.assert_array_equal(rec.intrinsics[:, 0, 0], rows[:, 0])
    assert rec.metadata["intrinsics"] == "given"
    assert rec.metadata["options"]["intrinsics"] == rows.tolist()
    out = tmp_path / "tracks"
    assert main(["track", str(video_dir), "-o", str(out), "--model", str(checkpoint), "--quiet",
                 "--points", "0,3.5,4.5", "--intrinsics", "30,31,16.5,12"]) == 0
    with np.load(out / "tracks.npz") as z:  # the query point unprojected through the given K
        x, y, depth = z["points_cam"][0, 0]
        np.testing.assert_allclose([x / depth * 30 + 16.5, y / depth * 31 + 12], [3.5, 4.5], atol=1e-4)
    for bad in ("30,31,16.5", "0,31,16.5,12", str(tmp_path / "missing.txt")):
        with pytest.raises(SystemExit):
            parse(["reconstruct", "v", "-o", "x", "--intrinsics", bad])
    assert "--intrinsics" in capsys.readouterr().err


def test_lens_flag_round_trip(tmp_path, checkpoint, video_dir):
    """--camera-model opencv --lens per_frame: the record holds the lens mode (metadata and
    the options run), and its lenses; the default shares one lens over the frames."""
    for lens in ("per_frame", "shared"):
        out = tmp_path / lens
        flags = ["--lens", lens] if lens == "per_frame" else []
        assert main(["reconstruct", str(video_dir), "-o", str(out), "--model", str(checkpoint), "--quiet",
                     "--track-grid", "2", "--camera-model", "opencv", *flags]) == 0
        rec = load_reconstruction(out / "reconstruction.npz")
        assert rec.camera_model == "opencv" and rec.metadata["lens"] == lens
        assert rec.metadata["options"]["lens"] == lens
        same = bool((rec.lens_params == rec.lens_params[0]).all())
        if lens == "per_frame":
            assert not same
        else:  # one lens for every frame, unless the random micro model's points admit none (then none is ok:
            assert same or not rec.camera_ok.any()  # torch 2.7's random weights give such points here)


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
