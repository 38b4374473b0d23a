"""Loop closure of a live stream (d4rt.pipeline.stream_loops) through the oracle with injected
per-chunk pose drift: the revisit is found when it arrives, and the correction it yields makes
the stream's past what the finished video's loop closure gives."""

import numpy as np
import pytest
from tests.pipeline.test_loops import drifting, orbit

from d4rt.data.synthetic import SyntheticConfig, generate
from d4rt.eval.pose import ate
from d4rt.pipeline import encode
from d4rt.pipeline.stream import stream
from d4rt.pipeline.stream_loops import FrameSpool
from d4rt.testing import OracleModel

OPTIONS = {"camera_grid": (8, 8), "progress": False, "resolution": (12, 16), "outputs": ("depth", "points")}


@pytest.fixture(scope="module")
def circle():
    return orbit(1.0, 60)  # one turn: the last chunk sees the first frames' place again


def _joined(steps, name):
    return np.concatenate([getattr(s.reconstruction, name) for s in steps])


@pytest.mark.parametrize("known", [False, True], ids=["estimated", "known-intrinsics"])
def test_a_streams_loop_closure_corrects_its_past_as_the_finished_videos_does(circle, known):
    k = circle.intrinsics[0]
    changes = {"intrinsics": (k[0, 0], k[1, 1], k[0, 2], k[1, 2])} if known else {}
    model = drifting(circle)
    offline = encode(circle.video, model, loop_closure=True, **OPTIONS, **changes).reconstruct()
    steps = list(stream(circle.video, model, loop_closure=True, **OPTIONS, **changes))
    found = [s for s in steps if s.correction is not None]
    assert len(found) == 1 and found[0].chunk == len(steps) - 1
    correction = found[0].correction
    assert [loop["chunks"] for loop in correction.report["loops"]] == \
        [loop["chunks"] for loop in offline.metadata["loop_closure"]["loops"]] == [[0, len(steps) - 1]]
    np.testing.assert_array_equal(correction.frames, np.arange(found[0].frames[0]))
    given = steps[0].reconstruction
    for name in ("depth", "points", "world_to_cam", "intrinsics"):
        given = type(given)(**{**given.__dict__, name: _joined(steps, name)})
    corrected = correction.corrected(given)
    np.testing.assert_allclose(corrected.world_to_cam, offline.world_to_cam, atol=1e-9)
    np.testing.assert_allclose(corrected.depth, offline.depth, rtol=1e-5)
    np.testing.assert_allclose(corrected.points, offline.points, atol=1e-5)
    truth = np.linalg.inv(circle.world_to_cam)
    assert ate(np.linalg.inv(corrected.world_to_cam), truth)[0] <= ate(np.linalg.inv(given.world_to_cam), truth)[0] / 4


def test_a_correction_keeps_each_frames_points_on_its_corrected_camera(circle):
    """Closed form: what the stream gave of a frame satisfies z(W2C p) = depth; after the
    correction the moved points sit at depth s·depth in front of the corrected camera."""
    steps = list(stream(circle.video, drifting(circle), loop_closure=True, **OPTIONS))
    correction = next(s.correction for s in steps if s.correction is not None)
    for step in steps[:-1]:
        for row, t in enumerate(step.frames):
            rec = step.reconstruction
            moved = correction.move(int(t), rec.points[row].reshape(-1, 3))
            w2c = correction.world_to_cam[t]
            z = moved @ w2c[2, :3] + w2c[2, 3]
            np.testing.assert_allclose(z, correction.scale[t] * rec.depth[row].reshape(-1), rtol=1e-4)


def test_a_stream_that_never_revisits_is_the_stream_without_loop_closure():
    clip = orbit(0.5, 24)
    model = drifting(clip)
    plain = list(stream(clip.video, model, **OPTIONS))
    closed = list(stream(clip.video, model, loop_closure=True, **OPTIONS))
    assert all(s.correction is None for s in closed)
    for a, b in zip(plain, closed):
        assert a.reconstruction == b.reconstruction


def test_a_stream_with_loop_closure_resumed_from_its_state_and_spool_goes_on_the_same(circle, tmp_path):
    model = drifting(circle)
    whole = list(stream(circle.video, model, loop_closure=True, **OPTIONS))
    first = stream(circle.video, model, loop_closure=True, spool=tmp_path, **OPTIONS)
    for _ in range(4):
        next(first)
    state = first.state()
    with pytest.raises(ValueError, match="resume with loop_closure needs spool="):
        stream(circle.video, model, loop_closure=True, resume=state, **OPTIONS)
    rest = list(stream(circle.video, model, loop_closure=True, resume=state, spool=tmp_path, **OPTIONS))
    assert len(rest) == len(whole) - 4
    for a, b in zip(whole[4:], rest):
        assert a.reconstruction == b.reconstruction and a.frames.tolist() == b.frames.tolist()
    np.testing.assert_array_equal(rest[-1].correction.world_to_cam, whole[-1].correction.world_to_cam)
    (tmp_path / "frames_000008.npy").unlink()
    with pytest.raises(FileNotFoundError, match="holds 20 of its 26 frames"):
        next(stream(circle.video, model, loop_closure=True, resume=state, spool=tmp_path, **OPTIONS))


def test_the_spool_gives_back_the_frames_it_was_given(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (10, 4, 5, 3), dtype=np.uint8)
    spool = FrameSpool(tmp_path)
    spool.write(0, frames[:4])
    spool.write(4, frames[4:10])
    ids = np.array([9, 0, 3, 4, 5])
    np.testing.assert_array_equal(spool[ids], frames[ids])
    np.testing.assert_array_equal(spool[slice(2, 7)], frames[2:7])
    again = FrameSpool(tmp_path)
    again.reopen(10)
    np.testing.assert_array_equal(again[slice(0, 10)], frames)
    temporary = FrameSpool()
    temporary.write(0, frames)
    folder = temporary.folder
    assert folder.is_dir()
    del temporary
    assert not folder.exists()


def test_loop_closure_in_a_stream_needs_frame_descriptors():
    clip = orbit(0.5, 12)

    class Plain(OracleModel):
        describe_frames = None

    with pytest.raises(TypeError, match="loop_closure needs a model with describe_frames"):
        next(stream(clip.video, Plain(clip, max_frames=4), loop_closure=True, **OPTIONS))


def test_a_short_circle_has_too_few_chunks_and_is_left_alone():
    clip = generate(SyntheticConfig(num_frames=14, height=24, width=32, num_objects=0, orbit=1.0, num_tracks=0),
                    seed=3)
    steps = list(stream(clip.video, drifting(clip), loop_closure=True, **OPTIONS))
    assert len(steps) == 2 and all(s.correction is None for s in steps)


def test_a_stream_folder_with_loop_closure_reads_back_corrected_and_goes_on_after_a_kill(circle, tmp_path):
    from d4rt.atomic import recorded_in
    from d4rt.stream_outputs import SPOOL, StreamWriter, read_stream

    model, record = drifting(circle), {"source": "circle", "options": {"loop_closure": True}}
    offline = encode(circle.video, model, loop_closure=True, **OPTIONS).reconstruct()
    out = tmp_path / "out"

    def run(stop=None):
        writer = StreamWriter(out, record)
        steps = stream(circle.video, model, loop_closure=True, resume=writer.resume, spool=out / SPOOL, **OPTIONS)
        with recorded_in(out):
            for step in steps:
                writer.write(step, steps.state())
                if writer.chunks == stop:
                    return  # killed here: the next run goes on from its state
        writer.finish()

    run(stop=5)
    assert len(list((out / SPOOL).glob("frames_*.npy"))) == 5
    run()
    got, _ = read_stream(out)
    np.testing.assert_allclose(got.world_to_cam, offline.world_to_cam, atol=1e-9)
    np.testing.assert_allclose(got.points, offline.points, atol=1e-5)
    np.testing.assert_allclose(got.depth, offline.depth, rtol=1e-5)
    as_given, _ = read_stream(out, corrected=False)
    assert not np.allclose(as_given.world_to_cam, offline.world_to_cam, atol=1e-3)
    trajectory = np.loadtxt(out / "trajectory.txt")
    np.testing.assert_allclose(trajectory[:, 1:4], np.linalg.inv(offline.world_to_cam)[:, :3, 3], atol=1e-6)
    assert not list((out / SPOOL).glob("frames_*.npy"))  # the spool goes once the stream is complete
    assert len(list((out / "corrections").glob("correction_*.npz"))) == 1


def test_a_spool_folder_holding_a_users_file_of_its_names_is_refused_never_replaced(tmp_path):
    clip = orbit(0.5, 12)
    mine = tmp_path / "frames_000000.npy"
    np.save(mine, np.arange(3))
    with pytest.raises(ValueError, match="refusing to replace .*frames_000000.npy"):
        list(stream(clip.video, drifting(clip), loop_closure=True, spool=tmp_path, **OPTIONS))
    np.testing.assert_array_equal(np.load(mine), np.arange(3))
    again = tmp_path / "again"
    list(stream(clip.video, drifting(clip), loop_closure=True, spool=again, **OPTIONS))
    list(stream(clip.video, drifting(clip), loop_closure=True, spool=again, **OPTIONS))  # its own files: replaced
