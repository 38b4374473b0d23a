"""The rerun 3D viewer: an .rrd written through `d4rt view --save` is read back and every
logged entity is checked against plain numpy references (projection, cameras, tracks)."""

import dataclasses
import sys

import numpy as np
import pytest

from d4rt.cli import main
from d4rt.data.synthetic import SyntheticConfig, generate
from d4rt.outputs import write_outputs
from d4rt.pipeline import encode
from d4rt.testing import OracleModel

GRID = (16, 24)  # map grid, half the 32x48 video: the pinholes must be rescaled


@pytest.fixture(scope="module")
def chunk_api():
    return pytest.importorskip("rerun.chunk", reason="rerun-sdk not installed (pip install 'd4rt-recon[viewer]')")


@pytest.fixture(scope="module")
def clip():
    return generate(SyntheticConfig(num_frames=6, height=32, width=48, num_tracks=16), seed=3)


@pytest.fixture(scope="module")
def rec_and_tracks(clip):
    scene = encode(clip.video, OracleModel(clip), resolution=GRID, progress=False)
    rec = scene.reconstruct()
    tracks = scene.track(clip.track_queries)
    rng = np.random.default_rng(0)
    rec.confidence = rng.random(rec.confidence.shape).astype(np.float32)
    rec.points[1, 3, 4] = np.nan  # a non-finite point is never shown
    return rec, tracks


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory, clip, rec_and_tracks):
    out = tmp_path_factory.mktemp("out")
    write_outputs(out, *rec_and_tracks[:1], clip.video, rec_and_tracks[1])
    return out


def read_rrd(chunk_api, path):
    """{entity path: {"static": bool, "frame": sorted frames, column: [value at each frame]}}."""
    rows = {}
    for chunk in chunk_api.RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        entry = rows.setdefault(chunk.entity_path, {"static": chunk.is_static, "columns": {}})
        frames = batch.column("frame").to_pylist() if "frame" in batch.schema.names else [None] * batch.num_rows
        for name in batch.schema.names:
            if name not in ("frame", "log_time", "rerun.controls.RowId"):
                values = entry["columns"].setdefault(name, {})
                values.update(zip(frames, batch.column(name).to_pylist()))
    entities = {}
    for path, entry in rows.items():
        frames = sorted({f for values in entry["columns"].values() for f in values}, key=lambda f: f or 0)
        entities[path] = {"static": entry["static"], "frame": frames}
        for name, values in entry["columns"].items():
            assert sorted(values, key=lambda f: f or 0) == frames, (path, name)
            entities[path][name] = [values[f] for f in frames]
    return entities


def unpack_rgb(colors):
    c = np.asarray(colors, np.uint64)
    return np.stack([(c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255], -1).astype(np.uint8)


@pytest.fixture(scope="module")
def logged(chunk_api, out_dir, tmp_path_factory):
    rrd = tmp_path_factory.mktemp("rrd") / "view.rrd"
    assert main(["view", str(out_dir), "--save", str(rrd)]) == 0
    assert len(chunk_api.RrdReader(rrd).blueprints()) == 1  # the default layout travels with the data
    return read_rrd(chunk_api, rrd)


def confident(rec, quantile=0.2):
    return (rec.confidence >= np.quantile(rec.confidence, quantile)) & np.isfinite(rec.points).all(-1)


def test_entities_and_frame_timeline(logged, rec_and_tracks):
    num_frames = rec_and_tracks[0].num_frames
    for path in ("/world", "/world/camera_path"):
        assert logged[path]["static"]
    for path in ("/world/points", "/world/camera", "/world/camera/image", "/world/camera/depth",
                 "/world/tracks/points", "/world/tracks/trails"):
        assert not logged[path]["static"]
        assert sorted(set(logged[path]["frame"])) == list(range(num_frames)), path
    rdf = [[3, 2, 5]]  # rerun ViewDir codes: Right=3, Down=2, Forward=5 (OpenCV axes)
    assert logged["/world"]["ViewCoordinates:xyz"][0] == rdf
    assert logged["/world/camera/image"]["Pinhole:camera_xyz"][0] == rdf


def test_points_per_frame_are_the_confident_points(logged, rec_and_tracks):
    rec = rec_and_tracks[0]
    keep = confident(rec)
    assert not keep[1, 3, 4] and 0 < keep.sum() < keep.size
    points = logged["/world/points"]
    assert points["frame"] == list(range(rec.num_frames))
    for t in range(rec.num_frames):
        positions = np.asarray(points["Points3D:positions"][t])
        assert len(positions) == keep[t].sum()
        np.testing.assert_allclose(positions, rec.points[t][keep[t]], rtol=1e-6)
        np.testing.assert_array_equal(unpack_rgb(points["Points3D:colors"][t]), rec.colors[t][keep[t]])


def test_cameras_pinholes_and_depth(logged, rec_and_tracks, clip):
    rec = rec_and_tracks[0]
    c2w = np.linalg.inv(rec.world_to_cam)
    cams = logged["/world/camera"]
    np.testing.assert_allclose(np.asarray(cams["Transform3D:translation"])[:, 0], c2w[:, :3, 3], atol=1e-6)
    rotations = np.asarray(cams["Transform3D:mat3x3"])[:, 0].reshape(-1, 3, 3).transpose(0, 2, 1)  # column-major
    np.testing.assert_allclose(rotations, c2w[:, :3, :3], atol=1e-6)
    path = np.asarray(logged["/world/camera_path"]["LineStrips3D:strips"][0][0])
    np.testing.assert_allclose(path, c2w[:, :3, 3], atol=1e-6)
    h, w = GRID
    depth = logged["/world/camera/depth"]
    for t in range(rec.num_frames):
        for entity in ("/world/camera/image", "/world/camera/depth"):
            k = np.asarray(logged[entity]["Pinhole:image_from_camera"][t][0]).reshape(3, 3).T
            assert logged[entity]["Pinhole:resolution"][t][0] == [w, h]
            np.testing.assert_allclose(k[:2, 2], [w / 2, h / 2], rtol=1e-6)
            np.testing.assert_allclose(np.diag(k)[:2], np.diag(rec.intrinsics[t])[:2] * [w / 48, h / 32], rtol=1e-6)
        # the logged pinhole projects frame t's world points onto the centres of their map pixels
        cam = np.einsum("ij,hwj->hwi", rec.world_to_cam[t, :3, :3], rec.points[t]) + rec.world_to_cam[t, :3, 3]
        u, v = k[0, 0] * cam[..., 0] / cam[..., 2] + k[0, 2], k[1, 1] * cam[..., 1] / cam[..., 2] + k[1, 2]
        y, x = np.mgrid[:h, :w] + 0.5
        finite = np.isfinite(u)
        np.testing.assert_allclose(u[finite], x[finite], atol=1e-3)
        np.testing.assert_allclose(v[finite], y[finite], atol=1e-3)
        buffer = np.frombuffer(bytes(depth["DepthImage:buffer"][t][0]), np.float32).reshape(h, w)
        np.testing.assert_array_equal(buffer, rec.depth[t])
        image = np.frombuffer(bytes(logged["/world/camera/image"]["Image:buffer"][t][0]), np.uint8)
        np.testing.assert_array_equal(image.reshape(h, w, 3), rec.colors[t])


def expected_trails(points, visible, t, length):
    """Plain loop: each track visible at t, back along its unbroken visible run (<= length frames)."""
    strips = []
    for i in range(len(points)):
        start = t
        while start > 0 and t - start + 1 < length and visible[i, start - 1]:
            start -= 1
        if visible[i, t] and t - start >= 1:
            strips.append(points[i, start:t + 1])
    return strips


def check_tracks(entities, tracks, trail_length, atol=1e-6):
    visible = tracks.visibility > 0.5
    assert visible.any() and not visible.all()
    pts, trails = entities["/world/tracks/points"], entities["/world/tracks/trails"]
    for t in range(visible.shape[1]):
        np.testing.assert_allclose(np.asarray(pts["Points3D:positions"][t]).reshape(-1, 3),
                                   tracks.points_world[visible[:, t], t], atol=atol)
        expected = expected_trails(tracks.points_world, visible, t, trail_length)
        got = trails["LineStrips3D:strips"][t]
        assert len(got) == len(expected)
        for strip, reference in zip(got, expected):
            np.testing.assert_allclose(np.asarray(strip), reference, atol=atol)
    colors = unpack_rgb(pts["Points3D:colors"][-1])
    assert len(np.unique(colors, axis=0)) == len(colors)  # one colour per track


def test_tracks_and_trails(logged, rec_and_tracks):
    check_tracks(logged, rec_and_tracks[1], trail_length=10)


def test_api_subsampling_short_trails_and_camera_frame_tracks(chunk_api, rec_and_tracks, tmp_path):
    from d4rt.viewer import save_rrd

    rec, tracks = rec_and_tracks
    cam_only = dataclasses.replace(tracks, points_world=None)  # world points rebuilt from the cameras
    path = save_rrd(rec, tmp_path / "sub.rrd", tracks=cam_only, max_points_per_frame=50, trail_length=3,
                    confidence_quantile=0.5, seed=1)
    logged = read_rrd(chunk_api, path)
    keep = confident(rec, 0.5)
    for t in range(rec.num_frames):
        positions = np.asarray(logged["/world/points"]["Points3D:positions"][t])
        assert len(positions) == min(50, keep[t].sum())
        allowed = {tuple(p) for p in rec.points[t][keep[t]].astype(np.float32)}
        assert len({tuple(p) for p in positions}) == len(positions) and {tuple(p) for p in positions} <= allowed
    check_tracks(logged, tracks, trail_length=3, atol=1e-4)


def test_video_frames_under_the_camera(chunk_api, rec_and_tracks, clip, tmp_path):
    from d4rt.viewer import save_rrd

    rec = rec_and_tracks[0]
    logged = read_rrd(chunk_api, save_rrd(rec, tmp_path / "video.rrd", video=clip.video))
    image = logged["/world/camera/image"]
    assert "/world/tracks/points" not in logged
    for t in range(rec.num_frames):
        assert image["Pinhole:resolution"][t][0] == [48, 32]
        k = np.asarray(image["Pinhole:image_from_camera"][t][0]).reshape(3, 3).T
        np.testing.assert_allclose(k, rec.intrinsics[t], rtol=1e-6)
        frame = np.frombuffer(bytes(image["Image:buffer"][t][0]), np.uint8).reshape(32, 48, 3)
        np.testing.assert_array_equal(frame, clip.video[t])


def test_bad_arguments(rec_and_tracks, clip, tmp_path):
    pytest.importorskip("rerun")
    from d4rt.viewer import save_rrd

    rec = rec_and_tracks[0]
    with pytest.raises(ValueError, match=r"\.rrd"):
        save_rrd(rec, tmp_path / "x.txt")
    with pytest.raises(ValueError, match="max_points_per_frame"):
        save_rrd(rec, tmp_path / "x.rrd", max_points_per_frame=0)
    with pytest.raises(ValueError, match="confidence_quantile"):
        save_rrd(rec, tmp_path / "x.rrd", confidence_quantile=1.5)
    with pytest.raises(ValueError, match="frames"):
        save_rrd(rec, tmp_path / "x.rrd", video=clip.video[:4])
    assert not (tmp_path / "x.rrd").exists()
    from d4rt.viewer import view

    with pytest.raises(ValueError, match="not both"):
        view(tmp_path, save=tmp_path / "x.rrd", web=True)


def test_load_tracks_round_trip_without_world_points(rec_and_tracks, tmp_path):
    from d4rt.io.export import load_tracks, save_tracks

    cam_only = dataclasses.replace(rec_and_tracks[1], points_world=None)
    loaded = load_tracks(save_tracks(cam_only, tmp_path / "tracks.npz"))
    assert loaded.points_world is None
    for field in ("queries", "points_cam", "uv_px", "visibility", "confidence"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(cam_only, field))
    np.savez(tmp_path / "other.npz", queries=cam_only.queries)
    with pytest.raises(ValueError, match="not a d4rt tracks file"):
        load_tracks(tmp_path / "other.npz")


def test_not_a_d4rt_folder_is_one_clear_error(tmp_path, capsys):
    pytest.importorskip("rerun")
    assert main(["view", str(tmp_path), "--save", str(tmp_path / "v.rrd")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a d4rt output folder" in err and "d4rt reconstruct" in err
    assert not (tmp_path / "v.rrd").exists()


def test_native_viewer_without_a_display_points_to_web_and_save(out_dir, capsys, monkeypatch):
    pytest.importorskip("rerun")
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(out_dir)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--web" in err and "--save" in err


def test_missing_rerun_names_the_extra(out_dir, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    assert main(["view", str(out_dir), "--save", str(tmp_path / "v.rrd")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'pip install "d4rt-recon[viewer]"' in err


def free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_web_viewer_is_served_offline_on_localhost(chunk_api, out_dir):
    """`d4rt view OUT --web` serves rerun's bundled page and wasm viewer from this machine."""
    import os
    import subprocess
    import time
    import urllib.request

    web, grpc = free_port(), free_port()
    env = {**os.environ, "BROWSER": "true"}  # no browser window from the test
    command = [sys.executable, "-m", "d4rt.cli", "view", str(out_dir), "--web", "--port", str(web),
               "--grpc-port", str(grpc)]
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline, page = time.monotonic() + 30, None
        while page is None and time.monotonic() < deadline and process.poll() is None:
            try:
                page = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2).read().decode()
            except OSError:
                time.sleep(0.3)
        assert page is not None, f"no web viewer on port {web}; exit {process.poll()}"
        assert "re_viewer.js" in page
        wasm = urllib.request.urlopen(f"http://127.0.0.1:{web}/re_viewer_bg.wasm", timeout=5).read()
        assert wasm[:4] == b"\0asm"
        assert process.poll() is None  # still serving
    finally:
        process.terminate()
        out, _ = process.communicate(timeout=10)
    assert f"http://localhost:{web}/?url=rerun%2Bhttp%3A%2F%2F" in out and str(grpc) in out


def test_a_stream_is_logged_step_by_step_at_its_frames(chunk_api, tmp_path):
    """What `d4rt stream --view` shows: each step at its frames, the camera path growing."""
    import rerun as rr

    from d4rt.pipeline.stream import stream
    from d4rt.viewer import log_stream_step

    clip = generate(SyntheticConfig(num_frames=20, height=32, width=48, num_tracks=4), seed=3)
    steps = list(stream(clip.video, OracleModel(clip, max_frames=8), points=clip.track_queries, resolution=GRID,
                        progress=False))
    recording = rr.RecordingStream("d4rt")
    recording.save(tmp_path / "stream.rrd")
    path = []
    for step in steps:
        log_stream_step(step, recording, path)
    recording.flush()
    recording.disconnect()
    logged = read_rrd(chunk_api, tmp_path / "stream.rrd")
    assert len(steps) > 1 and sorted(set(logged["/world/points"]["frame"])) == list(range(20))
    centres = np.concatenate([s.reconstruction.cam_to_world[:, :3, 3] for s in steps])
    camera_path = logged["/world/camera_path"]
    assert camera_path["frame"] == [int(s.frames[0]) for s in steps]
    np.testing.assert_allclose(np.asarray(camera_path["LineStrips3D:strips"][-1][0]), centres, rtol=1e-6)
