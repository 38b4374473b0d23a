"""d4rt.stream: a video reconstructed while it arrives equals the finished video's reconstruction."""

import threading
import time

import numpy as np
import pytest

from d4rt.data.synthetic import SyntheticConfig, generate
from d4rt.io.sources import FrameSource, open_source
from d4rt.pipeline import encode
from d4rt.pipeline.stream import stream
from d4rt.testing import OracleModel

OPTIONS = {"overlap": 3, "progress": False, "resolution": (12, 15),
           "outputs": ("depth", "confidence", "points", "normals")}
ARRAYS = ("depth", "confidence", "points", "normals", "colors", "intrinsics", "world_to_cam", "camera_ok",
          "distortion")


@pytest.fixture(scope="module")
def clip():
    return generate(SyntheticConfig(num_frames=27, height=32, width=40, num_tracks=24), seed=21)


def _model(clip):
    scales = {}

    def chunk_scale(start):  # each chunk decodes in its own (wrong) units, as a real model's
        return scales.setdefault(start, 1.0 if start == 0 else 0.5 + len(scales) * 0.4)

    return OracleModel(clip, max_frames=8, chunk_scale=chunk_scale)


def _joined(steps, name):
    values = [getattr(s.reconstruction, name) for s in steps]
    return None if values[0] is None else np.concatenate(values)


def _reported(steps, chunks, ids_and_tracks, num_frames, queries):
    """(stream's world points (N,T,3) NaN where not given, mask of the frames a stream
    reports: from the first new frame of each track's home chunk on)."""
    full = np.full((len(queries), num_frames, 3), np.nan)
    for step in steps:
        found = ids_and_tracks(step)
        if found is not None:
            full[found.ids[:, None], step.frames[None]] = found.tracks.points_world
    stops = np.array([b for _, b in chunks])
    firsts = np.array([0] + [b for _, b in chunks][:-1])
    home = np.searchsorted(stops, queries[:, 0], side="right")
    return full, np.arange(num_frames)[None] >= firsts[home][:, None]


@pytest.mark.parametrize("changes", [{}, {"intrinsics": (30.0, 30.0, 20.0, 16.0)},
                                     {"camera_model": "opencv", "lens": "per_frame"}],
                         ids=["estimated", "known-intrinsics", "lens-per-frame"])
def test_stream_equals_the_finished_videos_reconstruction(clip, changes):
    model = _model(clip)
    scene = encode(clip.video, model, **OPTIONS, **changes)
    offline = scene.reconstruct()
    points = clip.track_queries
    tracks = scene.track(points)
    dense = scene.track_all((6, 8), tracks_per_batch=32, world=True, progress=False).tracks
    steps = list(stream(iter(clip.video), model, points=points, dense=(6, 8), tracks_per_batch=32,
                        **OPTIONS, **changes))
    assert len(steps) == len(scene.chunks) >= 5
    assert [s.chunk_frames for s in steps] == scene.chunks
    np.testing.assert_array_equal(np.concatenate([s.frames for s in steps]), np.arange(len(clip.video)))
    for name in ARRAYS:
        got, want = _joined(steps, name), getattr(offline, name)
        assert (got is None) == (want is None), name
        if want is not None:
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=name)
    assert {s.reconstruction.camera_model for s in steps} == {offline.camera_model}
    # tracks: the finished video's on every frame from each track's home chunk on
    got, reported = _reported(steps, scene.chunks, lambda s: s.tracks, len(clip.video), points)
    want = np.where(reported[..., None], tracks.points_world, np.nan)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], atol=1e-6)
    assert (~reported).any() and np.isfinite(got).mean() > 0.3  # some tracks start later; most are tracked
    # dense tracks: the same tracks started at the same pixels, the same points where reported
    started = {}
    for step in steps:
        for i, q in zip(step.dense_tracks.ids, step.dense_tracks.tracks.queries):
            started.setdefault(int(i), q)
    np.testing.assert_array_equal(np.array([started[i] for i in range(len(started))]), dense.queries)
    got, reported = _reported(steps, scene.chunks, lambda s: s.dense_tracks, len(clip.video), dense.queries)
    want = np.where(reported[..., None], dense.points_world, np.nan)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], atol=1e-6)


@pytest.mark.parametrize("frames, reference", [(6, 2), (8, 3)], ids=["shorter-than-a-chunk", "one-chunk"])
def test_a_stream_of_one_clip_is_the_finished_clip(clip, frames, reference):
    video = clip.video[:frames]
    model = OracleModel(clip, max_frames=8)
    offline = encode(video, model, reference=reference, **OPTIONS).reconstruct()
    steps = list(stream(video, model, reference=reference, **OPTIONS))
    assert len(steps) == 1 and steps[0].reconstruction == offline


def test_stream_refusals_name_the_argument(clip):
    model = OracleModel(clip, max_frames=8)
    with pytest.raises(ValueError, match="reference must be a frame of the stream's first chunk"):
        next(stream(clip.video, model, reference=9, progress=False))
    with pytest.raises(ValueError, match="points"):
        next(stream(clip.video, model, points=[[0, 99, 5]], progress=False))
    changing = [clip.video[0], clip.video[1], clip.video[2][:16]]
    with pytest.raises(ValueError, match="stream frame 2 is 16x40"):
        list(stream(changing, model, progress=False))
    with pytest.raises(ValueError, match="no frame"):
        list(stream([], model, progress=False))
    with pytest.raises(ValueError, match="follow"):
        stream(clip.video, model, follow=True)


def test_steps_name_their_frames_numbers_in_the_source(clip):
    steps = list(stream(clip.video, OracleModel(clip, max_frames=8), stride=2, **OPTIONS))
    assert len(steps) > 1
    for step in steps:
        np.testing.assert_array_equal(step.source_frames, 2 * step.frames)


def test_a_real_time_source_drops_the_oldest_waiting_frames_and_says_so():
    produced = []

    def camera():  # a source that never waits: 40 frames, one every millisecond
        for i in range(40):
            produced.append(i)
            time.sleep(0.001)
            yield np.full((16, 16, 3), i, np.uint8)

    source = FrameSource(camera(), "camera", realtime=True, max_lag=3)
    got = []
    for number, frame in source.numbered():
        assert number == frame[0, 0, 0]  # its number in the source, after the drops
        got.append(int(frame[0, 0, 0]))
        time.sleep(0.01)  # compute ten times slower than the source
    assert len(produced) == 40 and got[-1] == 39 and got == sorted(got)
    assert source.dropped == 40 - len(got) > 0
    assert "dropped" in source.lag_report() and source.lag_report() is None  # said once


def test_a_url_is_read_through_ffmpeg_in_real_time_as_the_file_is(tmp_path):
    import functools
    import http.server

    import imageio_ffmpeg

    from d4rt.io.sources import is_live

    video = tmp_path / "clip.mp4"
    writer = imageio_ffmpeg.write_frames(str(video), (48, 32), fps=10, macro_block_size=1)
    writer.send(None)
    for t in range(6):
        writer.send(np.roll(np.random.default_rng(0).integers(0, 255, (32, 48, 3), dtype=np.uint8), 3 * t, axis=1))
    writer.close()
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(tmp_path)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_port}/clip.mp4"
        source = open_source(url)
        assert is_live(url) and source.realtime  # a URL is read by a thread at its own pace
        got = list(source)
    finally:
        server.shutdown()
    want = list(open_source(video))
    assert len(got) == len(want) == 6 and all((a == b).all() for a, b in zip(got, want))


def test_following_a_growing_file_with_an_ffmpeg_that_cannot_is_one_line(tmp_path, monkeypatch):
    import imageio_ffmpeg

    monkeypatch.setattr(imageio_ffmpeg, "__version__", "0.7.0")
    with pytest.raises(ValueError, match=r"needs imageio-ffmpeg >= 0\.8 .* this one is 0\.7\.0"):
        open_source(tmp_path / "live.ts", follow=True)


def test_a_followed_folder_gives_frames_as_they_are_written(tmp_path):
    from PIL import Image

    def write():
        for i in range(6):
            Image.fromarray(np.full((16, 16, 3), 40 * i, np.uint8)).save(tmp_path / f".{i}.png")
            (tmp_path / f".{i}.png").rename(tmp_path / f"{i:03d}.png")  # atomic, as a capture rig should
            time.sleep(0.05)
        (tmp_path / "END").touch()

    writer = threading.Thread(target=write)
    writer.start()
    start = time.monotonic()
    frames = [int(f[0, 0, 0]) for f in open_source(tmp_path, follow=True, timeout=5)]
    writer.join()
    assert frames == [40 * i for i in range(6)] and time.monotonic() - start < 4  # ended by END, not timeout


@pytest.mark.parametrize("after", [1, 3])
def test_a_stream_resumed_from_its_state_goes_on_as_the_uninterrupted_one(clip, after, tmp_path):
    model, changes = _model(clip), {"camera_model": "opencv", "lens": "shared", "intrinsics": None}
    changes.pop("intrinsics")
    whole = list(stream(clip.video, model, points=clip.track_queries, dense=(6, 8), tracks_per_batch=32,
                        **OPTIONS, **changes))
    first = stream(clip.video, model, points=clip.track_queries, dense=(6, 8), tracks_per_batch=32,
                   **OPTIONS, **changes)
    for _ in range(after):
        next(first)
    np.savez(tmp_path / "state.npz", **first.state())  # as `d4rt stream` keeps it
    with np.load(tmp_path / "state.npz") as saved:
        state = dict(saved)
    rest = list(stream(clip.video, model, points=clip.track_queries, dense=(6, 8), tracks_per_batch=32,
                       resume=state, **OPTIONS, **changes))
    assert [s.chunk for s in rest] == [s.chunk for s in whole[after:]]
    for got, want in zip(rest, whole[after:]):
        assert got.reconstruction == want.reconstruction
        for name in ("tracks", "dense_tracks"):
            np.testing.assert_array_equal(getattr(got, name).ids, getattr(want, name).ids)
            np.testing.assert_array_equal(getattr(got, name).tracks.points_world,
                                          getattr(want, name).tracks.points_world)
