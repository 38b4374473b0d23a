"""Loop closure of long videos (d4rt.pipeline.loops) through the oracle with injected per-chunk
pose drift: a trajectory back to its start is closed, one that never revisits is left alone."""

import numpy as np
import pytest
import torch

from d4rt.data.scene_gen import rodrigues
from d4rt.data.synthetic import SyntheticConfig, generate
from d4rt.eval.pose import ate
from d4rt.pipeline import encode, loops
from d4rt.testing import OracleModel

#: per-frame pose drift of every chunk (about 0.6° and 1 cm a frame; the same bias throughout)
DRIFT = np.eye(4)
DRIFT[:3, :3] = rodrigues(np.array([0.0, 0.01, 0.004]))
DRIFT[:3, 3] = [0.01, 0.0, 0.005]


def drifting(clip) -> OracleModel:
    return OracleModel(clip, max_frames=8, chunk_drift=lambda start: DRIFT)


def orbit(turns: float, frames: int):
    return generate(SyntheticConfig(num_frames=frames, height=24, width=32, num_objects=0, orbit=turns,
                                    num_tracks=0), seed=3)


def test_a_trajectory_back_to_its_start_is_closed():
    clip = orbit(1.0, 60)  # one turn: the last frame is the first one again
    truth = np.linalg.inv(clip.world_to_cam)
    model = drifting(clip)
    chained = encode(clip.video, model, camera_grid=(8, 8), progress=False).reconstruct(maps=False)
    scene = encode(clip.video, model, camera_grid=(8, 8), progress=False, loop_closure=True)
    closed = scene.reconstruct(maps=False)
    report = closed.metadata["loop_closure"]
    last = len(scene.chunks) - 1
    assert [0, last] in [loop["chunks"] for loop in report["loops"]]
    assert report["cost"][1] < report["cost"][0] and report["correction"]["max_rotation_deg"] > 5
    before = ate(np.linalg.inv(chained.world_to_cam), truth)[0]
    after = ate(np.linalg.inv(closed.world_to_cam), truth)[0]
    assert after <= before / 4, (before, after)
    assert "loop_closure" not in chained.metadata
    short = encode(clip.video[:8], model, camera_grid=(8, 8), progress=False, loop_closure=True)
    assert short.reconstruct(maps=False).metadata["loop_closure"]["skipped"] == "one chunk"
    np.testing.assert_allclose(closed.world_to_cam[0], np.eye(4), atol=1e-9)


def test_a_trajectory_that_never_revisits_finds_no_loop():
    clip = orbit(0.5, 24)  # half a turn looking outward: the end faces away from the start
    model = drifting(clip)
    plain = encode(clip.video, model, camera_grid=(8, 8), progress=False).reconstruct(maps=False)
    scene = encode(clip.video, model, camera_grid=(8, 8), progress=False, loop_closure=True)
    rec = scene.reconstruct(maps=False)
    assert rec.metadata["loop_closure"]["loops"] == []
    np.testing.assert_array_equal(rec.world_to_cam, plain.world_to_cam)
    # Even forced on the least similar pair, the verification sees no shared place.
    last = len(scene.chunks) - 1
    candidate = (0, last, 0, clip.video.shape[0] - 1, 1.0)
    assert loops.verify(model, scene.options, candidate, scene.chunks, clip.video.__getitem__, None,
                        [scene.chunk(0), scene.chunk(last)], [None, None]) is None


def test_candidates_are_the_most_similar_frames_of_chunks_apart():
    rng = np.random.default_rng(0)
    chunks = [(0, 4), (3, 7), (6, 10), (9, 13)]
    frames = rng.normal(size=(13, 16))
    frames[11] = frames[1] + 0.01 * rng.normal(size=16)  # frame 11 revisits frame 1
    frames[5] = frames[0]  # adjacent chunks and nearby frames never count
    descriptors = [frames[a:b] for a, b in chunks]
    found = loops.candidates(descriptors, chunks)
    assert [c[:4] for c in found] == [(0, 3, 1, 11)] and found[0][4] > 0.99


def test_a_network_model_describes_frames_and_runs_loop_closure():
    from d4rt.model import D4RT, D4RTConfig

    torch.manual_seed(0)
    cfg = D4RTConfig.preset("tiny", image_size=32, max_frames=8, enc_dim=64, enc_heads=2, enc_mlp_dim=128,
                            dec_dim=64, dec_heads=2, dec_mlp_dim=128)
    model = D4RT(cfg).eval()
    video = orbit(1.0, 24).video
    described = model.describe_frames(model.encode(video[:8]))
    assert described.shape == (8, 64) and (described[0] == described[1]).all()  # one tubelet
    rec = encode(video, model, progress=False, loop_closure=True).reconstruct(maps=False)
    assert "candidates" in rec.metadata["loop_closure"] and np.isfinite(rec.world_to_cam).all()


def test_loop_closure_is_an_option():
    with pytest.raises(ValueError, match="loop_closure must be True or False"):
        encode(np.zeros((4, 8, 8, 3), np.uint8), OracleModel(orbit(0.5, 4)), loop_closure="yes")


def test_loop_closure_needs_frame_descriptors():
    clip = orbit(0.5, 12)

    class Plain(OracleModel):
        describe_frames = None

    with pytest.raises(TypeError, match="loop_closure needs a model with describe_frames"):
        encode(clip.video, Plain(clip, max_frames=4), camera_grid=(4, 4), loop_closure=True,
               progress=False).cameras()
