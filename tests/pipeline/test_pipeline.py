"""reconstruct() on synthetic clips through an oracle decoder that answers every query
with the generator's exact labels: every task must then recover the ground truth."""

import numpy as np
import pytest
import torch

from d4rt.data.synthetic import SyntheticConfig, generate
from d4rt.geometry import invert_rigid
from d4rt.pipeline import encode, plan_chunks, reconstruct
from d4rt.pipeline.maps import MAP_OUTPUTS
from d4rt.testing import OracleModel
from d4rt.types import Queries


@pytest.fixture(scope="module")
def clip():
    return generate(SyntheticConfig(num_frames=8, height=40, width=56, num_tracks=64), seed=11)


@pytest.fixture(scope="module")
def scene(clip):
    return encode(clip.video, OracleModel(clip), progress=False)


@pytest.fixture(scope="module")
def rec(scene):
    return scene.reconstruct()


def unproject(depth, k, c2w):
    """World points of every pixel centre: a plain numpy reference."""
    h, w = depth.shape
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    cam = np.stack([(x - k[0, 2]) / k[0, 0] * depth, (y - k[1, 2]) / k[1, 1] * depth, depth], -1)
    return cam @ c2w[:3, :3].T + c2w[:3, 3]


def test_cameras_intrinsics_depth_points_are_exact(clip, rec):
    np.testing.assert_allclose(rec.intrinsics, clip.intrinsics, rtol=1e-4)
    np.testing.assert_allclose(rec.world_to_cam, clip.world_to_cam, atol=1e-4)
    np.testing.assert_allclose(rec.cam_to_world, clip.cam_to_world, atol=1e-4)
    assert rec.camera_ok.all()
    np.testing.assert_allclose(rec.depth, clip.depth, rtol=1e-5)
    for t in range(clip.num_frames):
        expected = unproject(clip.depth[t], clip.intrinsics[t], clip.cam_to_world[t])
        np.testing.assert_allclose(rec.points[t], expected, atol=1e-4)
    np.testing.assert_array_equal(rec.colors, clip.video)


def test_tracks_are_exact(clip, scene):
    tracks = scene.track(clip.track_queries)
    np.testing.assert_allclose(tracks.points_world, clip.tracks_3d, atol=1e-4)
    np.testing.assert_allclose(tracks.points_cam, clip.tracks_in_camera(), atol=1e-4)
    np.testing.assert_allclose(tracks.uv_px / [clip.width, clip.height], clip.tracks_2d, atol=1e-5)
    np.testing.assert_array_equal(tracks.visibility > 0.5, clip.visibility)


def test_reference_frame_is_the_world(clip):
    ref = 5
    rec = reconstruct(clip.video, OracleModel(clip), reference=ref, progress=False)
    expected = clip.world_to_cam @ invert_rigid(clip.world_to_cam[ref])
    np.testing.assert_allclose(rec.world_to_cam, expected, atol=1e-4)
    np.testing.assert_allclose(rec.world_to_cam[ref], np.eye(4), atol=1e-12)
    w2c = clip.world_to_cam[ref]
    gt_points = unproject(clip.depth[2], clip.intrinsics[2], clip.cam_to_world[2]) @ w2c[:3, :3].T + w2c[:3, 3]
    np.testing.assert_allclose(rec.points[2], gt_points, atol=1e-4)


def test_output_resolution(clip):
    rec = reconstruct(clip.video, OracleModel(clip), resolution=(20, 28), progress=False)
    assert rec.depth.shape == (8, 20, 28) and rec.points.shape == (8, 20, 28, 3)
    np.testing.assert_allclose(rec.intrinsics, clip.intrinsics, rtol=1e-4)  # still pixels of the video


def test_dense_tracking_covers_every_pixel(clip):
    model = OracleModel(clip)
    scene = encode(clip.video, model, progress=False)
    scene.reconstruct()
    before = model.queries_decoded
    dense = scene.track_all((20, 28), tracks_per_batch=256)
    s = dense.stats
    assert model.queries_decoded - before == s["queries_issued"] < s["naive_queries"] == 8 * 8 * 20 * 28
    assert s["coverage"] == 1.0 and dense.grid == (8, 20, 28)
    # every grid pixel lies on a started track: at its query, or where a track is visible
    covered = np.zeros((8, 20, 28), bool)
    q = dense.tracks.queries
    covered[q[:, 0].astype(int), (q[:, 2] * 20 / 40).astype(int), (q[:, 1] * 28 / 56).astype(int)] = True
    uv = dense.tracks.uv_px / [56, 40]
    vis = (dense.tracks.visibility > 0.5) & ((uv >= 0) & (uv < 1)).all(-1)
    n, t = np.nonzero(vis)
    covered[t, (uv[n, t, 1] * 20).astype(int), (uv[n, t, 0] * 28).astype(int)] = True
    assert covered.all()
    assert dense.tracks.points_cam.shape == (s["tracks_started"], 8, 3)
    # every started track is exact: compare with the oracle's direct answer
    sub = dense.tracks.queries[:50]
    direct = scene.track(sub)
    np.testing.assert_allclose(dense.tracks.points_cam[:50], direct.points_cam, atol=1e-5)


@pytest.mark.parametrize("order", ["earliest", "spread"])
def test_dense_tracking_static_scene_saves_most_queries(order):
    cfg = SyntheticConfig(num_frames=8, height=24, width=32, num_tracks=0, camera_motion=False,
                          motion_strength=0.0, zoom=False)
    static = generate(cfg, seed=3)
    scene = encode(static.video, OracleModel(static), progress=False)
    dense = scene.track_all(tracks_per_batch=64, order=order)
    ratio = dense.stats["naive_queries"] / dense.stats["queries_issued"]
    assert dense.stats["coverage"] == 1.0 and ratio > (7 if order == "earliest" else 5)
    with pytest.raises(ValueError, match="order"):
        scene.track_all(order="random")


def test_plan_chunks():
    assert plan_chunks(5, 8, 2) == [(0, 5)]
    assert plan_chunks(10, 4, 1) == [(0, 4), (3, 7), (6, 10)]
    chunks = plan_chunks(23, 8, 3)
    assert chunks[0][0] == 0 and chunks[-1][1] == 23
    assert all(b0 - a1 >= 3 for (_, b0), (a1, _) in zip(chunks, chunks[1:]))
    with pytest.raises(ValueError, match="overlap"):
        plan_chunks(10, 4, 4)


def test_long_video_chunks_realign_to_ground_truth():
    clip = generate(SyntheticConfig(num_frames=20, height=32, width=40, num_tracks=32), seed=21)
    scales = {}

    def chunk_scale(start):  # each chunk decodes in its own (wrong) units
        return scales.setdefault(start, 1.0 if start == 0 else 0.5 + len(scales) * 0.4)

    model = OracleModel(clip, max_frames=8, chunk_scale=chunk_scale)
    scene = encode(clip.video, model, overlap=3, reference=11, progress=False)
    rec = scene.reconstruct()
    assert len(scales) >= 3  # the video really went through several chunks
    np.testing.assert_allclose(rec.world_to_cam, clip.world_to_cam @ invert_rigid(clip.world_to_cam[11]), atol=1e-4)
    dense = scene.track_all((8, 10), tracks_per_batch=64)
    assert dense.stats["coverage"] == 1.0
    scene = encode(clip.video, model, overlap=3, progress=False)
    rec = scene.reconstruct()
    assert len(scales) >= 3  # the video really went through several chunks
    np.testing.assert_allclose(rec.world_to_cam, clip.world_to_cam, atol=1e-4)
    np.testing.assert_allclose(rec.intrinsics, clip.intrinsics, rtol=1e-4)
    np.testing.assert_allclose(rec.depth, clip.depth, rtol=1e-4)
    tracks = scene.track(clip.track_queries)
    # tracked frames are exact; a track is lost only when hidden in every shared frame
    known = np.isfinite(tracks.points_world).all(-1)
    assert known.mean() > 0.7
    np.testing.assert_allclose(tracks.points_world[known], clip.tracks_3d[known], atol=1e-3)
    np.testing.assert_allclose(tracks.points_cam[known], clip.tracks_in_camera()[known], atol=1e-3)
    np.testing.assert_array_equal(tracks.visibility[known] > 0.5, clip.visibility[known])
    assert (tracks.visibility[~known] == 0).all()


def test_degenerate_chunk_overlap_flags_every_later_chunk():
    clip = generate(SyntheticConfig(num_frames=14, height=24, width=32, num_tracks=0), seed=2)

    def collapse(start):  # the second chunk decodes every point at one place: no alignment
        return 0.0 if start > 0 else 1.0

    with pytest.warns(UserWarning) as record:
        rec = reconstruct(clip.video, OracleModel(clip, max_frames=6, chunk_scale=collapse), overlap=2,
                          progress=False)
    assert "chunks >= 1 are flagged" in str(record[0].message)
    assert rec.camera_ok[:6].all() and not rec.camera_ok[6:].any()  # frames 0-5 belong to chunk 0


@pytest.mark.parametrize("video, error, match", [
    (np.zeros((4, 32, 32), np.uint8), ValueError, r"\(T, H, W, 3\)"),
    (np.zeros((4, 32, 32, 1), np.uint8), ValueError, "grayscale"),
    (np.zeros((4, 32, 32, 4), np.uint8), ValueError, "RGBA"),
    (np.zeros((1, 32, 32, 3), np.uint8), ValueError, "at least 2 frames"),
    (np.zeros((4, 0, 32, 3), np.uint8), ValueError, "pixels a side"),
    (np.zeros((2, 16, 9000, 3), np.uint8), ValueError, "pixels a side"),
    (np.full((4, 32, 32, 3), np.nan, np.float32), ValueError, "NaN"),
    (np.full((4, 32, 32, 3), 2.0, np.float32), ValueError, r"\[0, 1\]"),
    (np.zeros((4, 32, 32, 3), np.int32), TypeError, "uint8"),
    ([[1, 2, 3]], TypeError, "numpy array"),
])
def test_bad_videos(video, error, match):
    with pytest.raises(error, match=match):
        reconstruct(video, model=object(), progress=False)


def test_bad_reconstruct_arguments(clip):
    with pytest.raises(ValueError, match="reference"):
        reconstruct(clip.video, OracleModel(clip), reference=8, progress=False)
    with pytest.raises(ValueError, match="resolution"):
        reconstruct(clip.video, OracleModel(clip), resolution=(0, 5), progress=False)
    for kwargs, match in [({"batch_size": 0}, "batch_size"), ({"keep_ratio": 0.0}, "keep_ratio"),
                          ({"stride": -1}, "stride"), ({"max_frames": -1}, "max_frames")]:
        with pytest.raises(ValueError, match=match):
            reconstruct(clip.video, OracleModel(clip), progress=False, **kwargs)
    with pytest.raises(ValueError, match="no such video"):
        reconstruct("/nonexistent/video.mp4", OracleModel(clip), progress=False)


def test_a_computed_and_a_loaded_reconstruction_are_the_same_record(rec, tmp_path):
    """d4rt.load gives back the record Scene.reconstruct made: same type, equal (every
    array, grid, video size, reference, metadata), the same properties; neither tracks."""
    import d4rt
    from d4rt.io.export import save_reconstruction

    back = d4rt.load(save_reconstruction(rec, tmp_path / "reconstruction.npz"))
    assert type(back) is type(rec) and back == rec and back.grid == rec.grid == (40, 56)
    public = [name for name in dir(rec) if not name.startswith("_")]
    assert public == [name for name in dir(back) if not name.startswith("_")]
    assert {"num_frames", "cam_to_world"} <= set(public) and not {"track", "track_all", "tracker"} & set(public)
    for name in public:
        mine, loaded = getattr(rec, name), getattr(back, name)
        if isinstance(mine, np.ndarray):
            assert mine.dtype == loaded.dtype, name
            np.testing.assert_array_equal(mine, loaded, err_msg=name)
        else:
            assert mine == loaded, name


def test_options_are_validated_once_when_made(clip):
    """d4rt.Options: frozen, normalised and validated in its constructor (and in every
    changed copy); encode takes one (keywords change it) and its Scene keeps it resolved."""
    import dataclasses

    import d4rt

    options = d4rt.Options(resolution=[6, 8], outputs="points", camera_grid=[8, 8])
    assert options.resolution == (6, 8) and options.outputs == ("points",) and options.camera_grid == (8, 8)
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.reference = 3
    for kwargs, match in [({"batch_size": 0}, "batch_size"), ({"keep_ratio": 0.0}, "keep_ratio"),
                          ({"stride": 0}, "stride"), ({"max_frames": 0}, "max_frames"),
                          ({"reference": -1}, "reference"), ({"memory_budget": -1}, "memory_budget"),
                          ({"chunk_length": 1}, "chunk_length must be an int in"),
                          ({"chunk_length": 4, "overlap": 4}, "overlap"), ({"resolution": "full"}, "'original'"),
                          ({"outputs": ()}, "outputs must name"), ({"camera_grid": (0, 4)}, "camera_grid"),
                          ({"progress": "yes"}, "progress"), ({"device": "tpu"}, "device must be")]:
        with pytest.raises(ValueError, match=match):
            d4rt.Options(**kwargs)
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(options, **kwargs)
    model = OracleModel(clip)
    scene = d4rt.encode(clip.video, model, options=options, reference=2, progress=False)
    assert scene.options == dataclasses.replace(options, reference=2, progress=False, chunk_length=8, overlap=2,
                                                autocast=True, precision="bf16")  # the oracle's clip: 8 frames
    rec = scene.reconstruct()
    assert rec.depth is None and rec.points.shape == (8, 6, 8, 3) and rec.grid == (6, 8)
    assert scene.reconstruct(outputs="depth", resolution="original").depth.shape == (8, 40, 56)
    assert scene.reconstruct(maps=False).colors is None
    with pytest.raises(TypeError, match="resolution"):
        d4rt.track(clip.video, [[0, 1.0, 1.0]], model, resolution=(6, 8))  # tracks decode no map
    with pytest.raises(TypeError, match="colour"):
        d4rt.reconstruct(clip.video, model, colour=True)
    with pytest.raises(TypeError, match="options must be a d4rt.Options"):
        d4rt.encode(clip.video, model, options={"reference": 1})
    with pytest.raises(ValueError, match="larger than the video"):
        d4rt.encode(clip.video, model, resolution=(80, 56))  # checked against the video at once


@pytest.mark.parametrize("name", ["encode", "reconstruct", "track"])
def test_help_documents_every_parameter(name):
    """help(d4rt.reconstruct) and co.: the signature lists every option by name with its
    default, and the docstring says what each parameter is."""
    import dataclasses
    import inspect
    import pydoc
    import re

    import d4rt
    from d4rt.pipeline.options import MAP_FIELDS

    function = getattr(d4rt, name)
    parameters = inspect.signature(function).parameters
    options = {f.name for f in dataclasses.fields(d4rt.Options)} - (set(MAP_FIELDS) if name == "track" else set())
    assert options <= set(parameters) and parameters["keep_ratio"].default == 0.85
    text = pydoc.render_doc(function, renderer=pydoc.plaintext)
    missing = [p for p in parameters if not re.search(rf"\b{p}\b", inspect.getdoc(function))]
    assert not missing, f"{name} does not document {missing}"
    assert all(f"{p}=" in text for p in options)


def test_bad_track_points(scene):
    for points, match in [(np.zeros((0, 3)), "non-empty"), (np.zeros((2, 2)), r"\(N, 3\)"),
                          ([[0, 1e9, 1]], "inside the frame"), ([[8, 1, 1]], "frame indices"),
                          ([[0.5, 1, 1]], "frame indices"), ([[0, np.nan, 1]], "NaN")]:
        with pytest.raises(ValueError, match=match):
            scene.track(points)


def test_torch_video_input(clip):
    rec = reconstruct(torch.from_numpy(clip.video), OracleModel(clip), progress=False)
    np.testing.assert_allclose(rec.depth, clip.depth, rtol=1e-5)


@pytest.fixture(scope="module")
def random_model():
    from d4rt.model import D4RT, D4RTConfig

    torch.manual_seed(0)
    cfg = D4RTConfig.preset("tiny", image_size=32, max_frames=8, enc_dim=64, enc_heads=2, enc_mlp_dim=128,
                            dec_dim=64, dec_heads=2, dec_mlp_dim=128)
    return D4RT(cfg).eval()


def test_patches_choose_where_the_decoder_reads_rgb(random_model):
    """``patches`` overrides the model's patch source per call (the high-resolution
    decoding configs): "input" patches come from the encoder's 32x32 input, "original" from
    the 48x64 frames, and the decoded maps differ."""
    clip = generate(SyntheticConfig(num_frames=4, height=48, width=64, num_tracks=0), seed=6)
    scenes = {p: encode(clip.video, random_model, patches=p, resolution="original", progress=False)
              for p in ("original", "input")}
    assert tuple(scenes["original"].chunk(0).frames.shape[2:4]) == (48, 64)
    assert tuple(scenes["input"].chunk(0).frames.shape[2:4]) == (32, 32)
    depth = {p: scene.maps(outputs=("depth",)).depth for p, scene in scenes.items()}
    assert np.abs(depth["original"] - depth["input"]).max() > 1e-4
    default = encode(clip.video, random_model, resolution="original", progress=False)
    np.testing.assert_array_equal(default.maps(outputs=("depth",)).depth, depth["original"])  # the model's own
    with pytest.raises(ValueError, match="patches must be"):
        encode(clip.video, random_model, patches="model_input")


def test_a_model_without_patches_refuses_the_patches_option(random_model):
    """``patches=`` has no effect on a model without the local RGB patch (``local_patch=False``):
    an explicit one is a ValueError naming it, the default (None) decodes, keeping no frames."""
    from d4rt.model import D4RT

    model = D4RT(random_model.config.replace(local_patch=False)).eval()
    clip = generate(SyntheticConfig(num_frames=4, height=24, width=32, num_tracks=0), seed=6)
    for patches in ("original", "input"):
        with pytest.raises(ValueError, match=f"patches='{patches}' has no effect.*local_patch=False"):
            encode(clip.video, model, patches=patches, progress=False).chunk(0)
    scene = encode(clip.video, model, resolution=(6, 8), progress=False)
    assert scene.chunk(0).frames is None
    rec = scene.reconstruct()
    assert rec.depth.shape == (4, 6, 8) and np.isfinite(rec.depth).all()


def test_real_model_any_frame_count_and_chunks(random_model):
    """The network path: an odd frame count (tubelets of 2) and a chunked long video."""
    clip = generate(SyntheticConfig(num_frames=19, height=24, width=32, num_tracks=8), seed=4)
    odd_scene = encode(clip.video[:7], random_model, progress=False)
    odd = odd_scene.reconstruct()
    assert odd.depth.shape == (7, 24, 32) and odd.world_to_cam.shape == (7, 4, 4)
    assert np.isfinite(odd.depth).all() and odd_scene.track([[6, 3.0, 4.0]]).points_cam.shape == (1, 7, 3)
    long_scene = encode(clip.video, random_model, resolution=(6, 8), overlap=2, progress=False)
    long = long_scene.reconstruct()
    assert long.depth.shape == (19, 6, 8) and np.isfinite(long.world_to_cam).all()
    np.testing.assert_allclose(long.world_to_cam[0], np.eye(4), atol=1e-9)
    tracks = long_scene.track(clip.track_queries)
    assert tracks.points_world.shape == (8, 19, 3)
    for bad in (5, 0, 10):
        with pytest.raises(ValueError, match="chunk_length must be an int in"):
            reconstruct(clip.video, random_model, chunk_length=bad, progress=False)
    with pytest.raises(ValueError, match="overlap"):
        reconstruct(clip.video, random_model, overlap=8, progress=False)


DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(),
                                                               reason="no CUDA device"))]


@pytest.mark.parametrize("device", DEVICES)
def test_every_device_gives_host_arrays(random_model, device):
    import copy

    clip = generate(SyntheticConfig(num_frames=6, height=24, width=32, num_tracks=8), seed=5)
    model = copy.deepcopy(random_model)
    scene = encode(clip.video, model, device=device, resolution=(12, 16), progress=False)
    rec = scene.reconstruct()
    assert model.device.type == device
    for name in ("depth", "confidence", "points", "intrinsics", "world_to_cam"):
        value = getattr(rec, name)
        assert isinstance(value, np.ndarray) and np.isfinite(value).all(), name
    assert rec.normals is None  # not asked for by default
    assert isinstance(scene.track([[0, 3.0, 4.0]]).points_cam, np.ndarray)


def test_default_grid_is_tied_to_the_model_input():
    from d4rt.pipeline.maps import check_resolution, map_grid

    assert map_grid((720, 1296), None, 128) == (142, 256)  # aspect kept, long side 2 x 128
    assert map_grid((1080, 1920), None, 256) == (288, 512)
    assert map_grid((96, 128), None, 128) == (96, 128)  # never above the video
    assert map_grid((96, 128), None, None) == (96, 128)  # no input size (oracle): original
    assert map_grid((720, 1296), "original", 128) == (720, 1296)
    assert map_grid((720, 1296), (36, 64), 128) == (36, 64)
    for bad, match in [("full", "'original'"), ((0, 5), "positive"), ((2.5, 4), "positive"),
                       ((4,), "positive")]:
        with pytest.raises(ValueError, match=match):
            check_resolution(bad)
    with pytest.raises(ValueError, match="larger than the video"):
        map_grid((720, 1296), (800, 64), 128)


def test_only_the_maps_asked_for_are_decoded(clip, rec):
    model = OracleModel(clip)
    depth_only = reconstruct(clip.video, model, outputs=("depth",), progress=False)
    cameras = 2 * 8 * 16 * 16
    assert model.queries_decoded == cameras + 8 * 40 * 56  # own-camera queries only
    assert depth_only.points is None and depth_only.confidence is None
    np.testing.assert_array_equal(depth_only.depth, rec.depth)
    model.queries_decoded = 0
    points_only = reconstruct(clip.video, model, outputs="points", progress=False)
    assert model.queries_decoded == cameras + 8 * 40 * 56 and points_only.depth is None
    np.testing.assert_array_equal(points_only.points, rec.points)
    with_normals = reconstruct(clip.video, OracleModel(clip), outputs=MAP_OUTPUTS, progress=False)
    assert with_normals.normals.shape == (8, 40, 56, 3)
    with pytest.raises(ValueError, match="outputs must name"):
        reconstruct(clip.video, model, outputs=("depth", "colour"), progress=False)
    with pytest.raises(ValueError, match="outputs must name"):
        reconstruct(clip.video, model, outputs=(), progress=False)


def test_streamed_batches_land_in_place(clip, rec, monkeypatch):
    """Tiny decode steps (queries split mid-row, mid-frame) give the same maps."""
    from d4rt.pipeline import decoding

    monkeypatch.setattr(decoding, "STREAM_STEP", 97)
    small = reconstruct(clip.video, OracleModel(clip), outputs=MAP_OUTPUTS, progress=False)
    np.testing.assert_array_equal(small.depth, rec.depth)
    np.testing.assert_array_equal(small.points, rec.points)
    np.testing.assert_array_equal(small.confidence, rec.confidence)


def test_long_video_maps_stream_into_one_array_per_map():
    """Chunked: every frame's maps written once, aligned to the ground truth."""
    clip = generate(SyntheticConfig(num_frames=20, height=24, width=32, num_tracks=8), seed=2)
    model = OracleModel(clip, max_frames=8, chunk_scale=lambda start: 1.0 + 0.1 * start)
    rec = reconstruct(clip.video, model, overlap=3, outputs=("depth", "points"), progress=False)
    assert rec.confidence is None and rec.points.dtype == np.float32
    np.testing.assert_allclose(rec.depth, clip.depth, rtol=1e-4)
    for t in (0, 9, 19):
        expected = unproject(clip.depth[t], clip.intrinsics[t], clip.cam_to_world[t])
        np.testing.assert_allclose(rec.points[t], expected, atol=1e-3)


def test_bad_devices(clip):
    for bad in ("tpu", "cuda:x", 3):
        with pytest.raises(ValueError, match="device must be"):
            reconstruct(clip.video, OracleModel(clip), device=bad, progress=False)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            reconstruct(clip.video, OracleModel(clip), device="cuda", progress=False)


def test_track_decodes_no_maps(clip, scene, rec):
    import d4rt

    model = OracleModel(clip)
    tracks = d4rt.track(clip.video, clip.track_queries, model, progress=False)
    n, frames = len(clip.track_queries), clip.num_frames
    # tracks and the camera fit's grid (the intrinsics that put tracks through their query
    # points, pipeline.tracking.through_queries): no map
    camera_queries = 2 * frames * 16 * 16
    assert model.queries_decoded == 2 * n * frames + camera_queries
    expected = scene.track(clip.track_queries)
    np.testing.assert_array_equal(tracks.points_world, expected.points_world)
    np.testing.assert_array_equal(tracks.visibility, expected.visibility)
    cameras_only = reconstruct(clip.video, OracleModel(clip), maps=False, progress=False)
    assert cameras_only.depth is None and cameras_only.colors is None and cameras_only.grid == (40, 56)
    np.testing.assert_allclose(cameras_only.world_to_cam, rec.world_to_cam, atol=1e-12)
    for points, match in [(np.zeros((0, 3)), "non-empty"), ([[9, 1, 1]], "frame indices"),
                          ([[0, 1e6, 1]], "inside the frame")]:
        with pytest.raises(ValueError, match=match):
            d4rt.track(clip.video, points, model, progress=False)


@pytest.mark.parametrize("frames", [8, 20])  # one chunk; chunks of 8 (OracleModel max_frames)
def test_tracks_pass_through_their_query_points(frames):
    """At its source frame a track is at its query pixel, visible, and its 3D point is that
    pixel unprojected at the decoded depth (camera and world); also for every dense track."""
    import d4rt

    clip = generate(SyntheticConfig(num_frames=frames, height=24, width=32, num_tracks=16), seed=3)
    model = OracleModel(clip, max_frames=8, chunk_scale=lambda start: 1.0 + 0.05 * start)
    scene = d4rt.encode(clip.video, model, progress=False)
    rng = np.random.default_rng(0)
    points = np.stack([rng.integers(0, frames, 16), rng.uniform(0, 32, 16), rng.uniform(0, 24, 16)], -1)
    for tracks in (scene.track(points), scene.track_all((6, 8), tracks_per_batch=32).tracks):
        _assert_through_queries(tracks, scene)


@pytest.mark.parametrize("model", [None, "micro"])  # the embedded default; an untrained micro model
def test_a_trained_or_untrained_model_tracks_through_the_query_points(model, checkpoint):
    import d4rt
    from conftest import pattern_video

    video = pattern_video(4, frames=8, height=48, width=64)
    scene = d4rt.encode(video, checkpoint if model == "micro" else None, progress=False)
    points = np.array([[0, 40.0, 20.0], [3, 12.5, 8.5], [7, 63.0, 47.0]])
    _assert_through_queries(scene.track(points), scene)


def test_a_frame_without_a_fitted_camera_keeps_its_decoded_point():
    """Where frame t's focal could not be estimated (0, NaN) the query pixel cannot be
    unprojected, and where its pose fit failed (ok False) the world point is not moved by it:
    the decoded points stay; the 2D position and visibility are the query's all the same."""
    from d4rt.pipeline.cameras import Cameras
    from d4rt.pipeline.tracking import through_queries
    from d4rt.types import Tracks

    rng = np.random.default_rng(1)
    decoded = Tracks(queries=np.array([[0, 4.5, 3.5], [1, 2.0, 1.0], [2, 6.0, 5.0]]),
                     points_cam=rng.normal(size=(3, 3, 3)).astype(np.float32),
                     points_world=rng.normal(size=(3, 3, 3)).astype(np.float32),
                     uv_px=rng.normal(size=(3, 3, 2)).astype(np.float32),
                     visibility=np.zeros((3, 3), np.float32), confidence=np.ones((3, 3), np.float32))
    k = np.tile(np.array([[10.0, 0, 4], [0, 10.0, 3], [0, 0, 1]]), (3, 1, 1))
    k[1, 0, 0], k[2, 1, 1] = 0.0, np.nan
    poses = np.tile(np.eye(4), (3, 1, 1))
    cams = Cameras(intrinsics=k, world_to_cam=poses, cam_to_world=poses, ok=np.array([False, True, True]))
    out = through_queries(decoded, cams)
    n, t = np.arange(3), np.arange(3)
    np.testing.assert_array_equal(out.uv_px[n, t], decoded.queries[:, 1:].astype(np.float32))
    assert (out.visibility[n, t] == 1).all()
    z = decoded.points_cam[0, 0, 2]
    np.testing.assert_allclose(out.points_cam[0, 0], [0.05 * z, 0.05 * z, z], rtol=1e-6)
    np.testing.assert_array_equal(out.points_cam[1:][[0, 1], [1, 2]], decoded.points_cam[1:][[0, 1], [1, 2]])
    np.testing.assert_array_equal(out.points_world[n, t], decoded.points_world[n, t])  # no pose, no focal


def _assert_through_queries(tracks, scene):
    n = np.arange(len(tracks.queries))
    t = tracks.queries[:, 0].astype(int)
    np.testing.assert_array_equal(tracks.uv_px[n, t], tracks.queries[:, 1:].astype(np.float32))
    assert (tracks.visibility[n, t] == 1).all()
    cams = scene.cameras()
    k = cams.intrinsics[t]
    fitted = np.isfinite(k).all((1, 2)) & (k[:, 0, 0] > 0) & (k[:, 1, 1] > 0)  # else decoded points stay
    assert fitted.any(), "no query frame with a fitted camera: nothing checked"
    cam = tracks.points_cam[n, t].astype(np.float64)
    projected = np.einsum("nij,nj->ni", k, cam)[fitted]
    np.testing.assert_allclose(projected[:, :2] / projected[:, 2:], tracks.queries[fitted, 1:], atol=1e-3)
    height, width = scene.video_size
    uv = torch.tensor(tracks.queries[:, 1:] / [width, height], dtype=torch.float32)
    ti = torch.from_numpy(t)
    depth = scene.query(Queries(uv, ti, ti, ti)).points[:, 2].numpy()
    np.testing.assert_allclose(cam[:, 2], depth, rtol=1e-5)
    if tracks.points_world is not None:
        world = np.einsum("nij,nj->ni", cams.cam_to_world[t, :3, :3], cam) + cams.cam_to_world[t, :3, 3]
        posed = fitted & cams.ok[t]
        np.testing.assert_allclose(tracks.points_world[n, t][posed], world[posed], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("frames", [8, 20])  # one chunk; three chunks
def test_the_maps_time_estimate_is_within_1_5x_of_the_decode(frames, monkeypatch, capsys):
    """A timed decode (a clock the decoder advances: the first batch 30x slower, as a cold
    start, and every batch's cost off by up to ±30 %): the estimate printed a few batches in
    is within 1.5x of the time the maps took."""
    import re

    import d4rt
    from d4rt.pipeline import decoding

    clip = generate(SyntheticConfig(num_frames=frames, height=40, width=56, num_tracks=0), seed=1)
    now, rng = [0.0], np.random.default_rng(0)

    class Timed(OracleModel):
        calls = 0

        def decode(self, scene, queries, **options):
            cold = 30 if self.calls == 0 else 1
            now[0] += 3e-3 * len(queries) * cold * rng.uniform(0.7, 1.3)
            self.calls += 1
            return super().decode(scene, queries, **options)

    monkeypatch.setattr(decoding, "clock", lambda: now[0])
    monkeypatch.setattr(decoding, "STREAM_STEP", 512)
    scene = d4rt.encode(clip.video, Timed(clip, max_frames=8), progress=True)
    scene.cameras()  # the decoder's cold start, as before maps in reconstruct
    Timed.calls = 0  # ... and a cold start of the maps' own (the worst case for an estimate)
    start = now[0]
    scene.maps()
    took = now[0] - start
    estimate = float(re.search(r"M queries, about (\d+) s at", capsys.readouterr().err).group(1))
    assert took / 1.5 <= estimate <= took * 1.5, (estimate, took)


def test_layers_talk_downward_only():
    """Reading a video and writing exports never import the pipeline."""
    import subprocess
    import sys

    code = ("import sys, d4rt.io.export, d4rt.io.video, d4rt.types, d4rt.model; "
            "print(sorted(m for m in sys.modules if m.startswith('d4rt.pipeline')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_square_pixels_take_the_geometric_mean_of_both_axes(random_model):
    clip = generate(SyntheticConfig(num_frames=4, height=24, width=32, num_tracks=8), seed=6)
    free = reconstruct(clip.video, random_model, square_pixels=False, progress=False)
    square = reconstruct(clip.video, random_model, progress=False)  # the default
    f = np.sqrt(free.intrinsics[:, 0, 0] * free.intrinsics[:, 1, 1])
    np.testing.assert_allclose(square.intrinsics[:, 0, 0], f, rtol=1e-6)
    np.testing.assert_allclose(square.intrinsics[:, 1, 1], f, rtol=1e-6)
    np.testing.assert_allclose(square.world_to_cam, free.world_to_cam, atol=1e-9)


class CountingOracle(OracleModel):
    """The oracle, counting encode calls."""

    encodes = 0

    def encode(self, video, autocast: bool = False):
        self.encodes += 1
        return super().encode(video, autocast)


@pytest.mark.parametrize("order", ["earliest", "spread"])
def test_long_video_dense_tracking_encodes_each_chunk_once_forward(order):
    """Algorithm 1 on 5 chunks: every round of a chunk runs on its one scene; only the final
    backward sweep (tracks started in later chunks reaching back) encodes chunks again."""
    clip = generate(SyntheticConfig(num_frames=20, height=24, width=32, num_tracks=8), seed=12)
    model = CountingOracle(clip, max_frames=6)
    scene = encode(clip.video, model, overlap=2, resolution=(6, 8), progress=False)
    scene.reconstruct()
    chunks = len(plan_chunks(20, 6, 2))
    assert chunks == 5 and model.encodes == chunks
    model.encodes, before = 0, model.queries_decoded
    dense = scene.track_all((6, 8), tracks_per_batch=16, order=order)
    assert dense.stats["iterations"] > 2 * chunks  # many rounds ...
    assert model.encodes <= 2 * chunks - 1  # ... yet a forward and a backward sweep at most
    assert dense.stats["coverage"] == 1.0
    assert model.queries_decoded - before == dense.stats["queries_issued"]
    # every tracked frame of every dense track is the oracle's exact answer (one chunk's view)
    direct = scene.track(dense.tracks.queries[:40])
    known = np.isfinite(direct.points_cam).all(-1)
    np.testing.assert_allclose(dense.tracks.points_cam[:40][known], direct.points_cam[known], atol=1e-5)
    np.testing.assert_array_equal(np.isfinite(dense.tracks.points_cam[:40]).all(-1), known)
    model.encodes = 0
    scene.track([[0, 5.0, 5.0], [0, 20.0, 12.0]])  # frame-0 points: the forward sweep alone
    assert model.encodes <= chunks


def _five_chunks():
    clip = generate(SyntheticConfig(num_frames=20, height=24, width=32, num_tracks=8), seed=12)
    return clip, dict(overlap=2, progress=False)


def test_a_scene_encodes_each_chunk_once_for_every_question():
    """Cameras, 256 tracks, maps and Algorithm 1 on a 5-chunk video: 5 encodes in all, and the
    same answers as the one-call functions."""
    import d4rt

    clip, options = _five_chunks()
    model = CountingOracle(clip, max_frames=6)
    scene = d4rt.encode(clip.video, model, **options)
    assert len(scene.chunks) == 5 and model.encodes == 0  # encoded lazily
    cams = scene.cameras()
    points = np.stack(np.meshgrid(np.arange(16) * 2.0 + 0.5, np.arange(16) * 1.5 + 0.5), -1).reshape(-1, 2)
    tracks = scene.track(np.concatenate([np.zeros((256, 1)), points], 1))
    rec = scene.reconstruct(resolution=(6, 8))
    dense = scene.track_all((6, 8), tracks_per_batch=16)
    assert model.encodes == 5 and scene.encodes == 5
    assert dense.stats["coverage"] == 1.0
    np.testing.assert_array_equal(cams.world_to_cam, rec.world_to_cam)
    one_call = reconstruct(clip.video, CountingOracle(clip, max_frames=6), resolution=(6, 8), **options)
    for name in ("depth", "points", "intrinsics", "world_to_cam", "camera_ok"):
        np.testing.assert_array_equal(getattr(rec, name), getattr(one_call, name), err_msg=name)
    counting = CountingOracle(clip, max_frames=6)
    direct = d4rt.track(clip.video, tracks.queries, counting, **options)
    assert counting.encodes == 5  # d4rt.track on the same video: each chunk once
    np.testing.assert_array_equal(direct.points_world, tracks.points_world)


def test_a_scene_beyond_its_memory_budget_encodes_again_with_the_same_answers(monkeypatch):
    import d4rt
    from d4rt.pipeline import scene as scene_module

    clip, options = _five_chunks()
    kept = d4rt.encode(clip.video, CountingOracle(clip, max_frames=6), **options).reconstruct(resolution=(6, 8))
    monkeypatch.setattr(scene_module, "_nbytes", lambda encoded: 100)  # the oracle's chunks hold no tensors
    model = CountingOracle(clip, max_frames=6)
    scene = d4rt.encode(clip.video, model, memory_budget=150, **options)  # room for one chunk
    rec = scene.reconstruct(resolution=(6, 8))
    assert model.encodes == 10  # cameras, then maps, each visiting the 5 chunks
    np.testing.assert_array_equal(rec.points, kept.points)


def test_scene_query_answers_raw_queries_in_the_video_scale(clip):
    """The paper's raw (u, v, t_src, t_tgt, t_cam) interface: on one chunk the oracle's exact
    labels; across chunks with a wrong per-chunk scale, the scale of the video."""
    import d4rt
    from d4rt.types import Queries

    uv = torch.tensor([[0.3, 0.4], [0.7, 0.2], [0.5, 0.5]])
    queries = Queries(uv, torch.tensor([0, 2, 5]), torch.tensor([1, 2, 7]), torch.tensor([0, 3, 6]))
    model = OracleModel(clip)
    np.testing.assert_allclose(d4rt.encode(clip.video, model, progress=False).query(queries).points,
                               clip.targets(queries).points, atol=1e-6)
    scaled = OracleModel(clip, max_frames=4, chunk_scale=lambda start: 1.0 + start)
    scene = d4rt.encode(clip.video, scaled, overlap=2, progress=False)
    got = scene.query(queries)
    np.testing.assert_allclose(got.points, clip.targets(queries).points, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="one chunk"):
        scene.query(Queries(uv[:1], torch.tensor([0]), torch.tensor([7]), torch.tensor([0])))


def test_encoded_chunk_size_counts_tokens_keys_values_and_frames(checkpoint):
    from d4rt.model import D4RT
    from d4rt.pipeline.scene import _nbytes

    encoded = D4RT.from_pretrained(checkpoint).encode(torch.zeros(4, 24, 32, 3, dtype=torch.uint8))
    tensors = [encoded.F, encoded.frames, encoded.aspect_ratio, *(t for kv in encoded.kv for t in kv)]
    assert _nbytes(encoded) == sum(t.numel() * t.element_size() for t in tensors) > 0
