"""Benchmark runners, tables and CLI with hand-built Clip-like objects (no model needed)."""

import argparse
import json
import sys
import types
from types import SimpleNamespace

import numpy as np
import pytest

from d4rt.eval.baselines import oracle_reconstruction, static_baseline_reconstruction, static_tracks
from d4rt.eval.benchmarks import BENCHMARKS, DatasetNotFoundError
from d4rt.eval.cli import add_eval_arguments, run_eval
from d4rt.eval.datasets import folder, sintel, tapvid3d
from d4rt.eval.loading import load_clips
from d4rt.eval.runners import run_benchmark
from d4rt.eval.scoring import resize_bilinear, unproject
from d4rt.eval.tables import markdown_report, write_results


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def make_clip(seed=0, t=4, h=12, w=16, n=5, source="synthetic", straight=False):
    rng = np.random.default_rng(seed)
    k = np.array([[20.0, 0, w / 2], [0, 20.0, h / 2], [0, 0, 1]])
    c2w = np.tile(np.eye(4), (t, 1, 1))
    for i in range(t):
        c2w[i, :3, :3] = _rot_z(0.05 * i)
        c2w[i, :3, 3] = [0.1 * i, 0.0, 0.0] if straight else [0.1 * i, 0.05 * i * i, 0.02 * i]
    c2w[0] = np.eye(4)
    tracks = rng.normal(size=(n, 1, 3)) + [0, 0, 5.0] + np.linspace(0, 0.2, t)[None, :, None]
    vis = rng.random((n, t)) > 0.3
    vis[:, 0] = True
    return SimpleNamespace(
        video=rng.integers(0, 255, size=(t, h, w, 3), dtype=np.uint8),
        depth=rng.uniform(1.0, 10.0, size=(t, h, w)).astype(np.float32),
        intrinsics=np.tile(k, (t, 1, 1)),
        world_to_cam=np.linalg.inv(c2w),
        tracks_3d=tracks,
        visibility=vis,
        track_queries=np.stack([np.zeros(n), rng.uniform(0, w, n), rng.uniform(0, h, n)], 1),
        name=f"clip{seed}",
        source=source,
        meta={},
    )


def scaled_oracle(scale):
    """The ground truth in another unit: every length times ``scale``."""

    def rec_fn(clip):
        rec = oracle_reconstruction(clip)
        rec.depth = rec.depth * scale
        rec.points = rec.points * scale
        rec.cam_to_world = rec.cam_to_world.copy()
        rec.cam_to_world[:, :3, 3] *= scale
        inner = rec.track

        def track(q):
            tr = inner(q)
            return SimpleNamespace(points_cam=tr.points_cam * scale,
                                   points_world=tr.points_world * scale,
                                   visibility=tr.visibility)

        rec.track = track
        return rec

    return rec_fn


def test_oracle_scores_perfect():
    clips = [make_clip(0), make_clip(1)]
    run = run_benchmark(clips, reconstruct_clip_fn=oracle_reconstruction, progress=False)
    s = run.summary
    assert s["depth"]["scale"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert s["depth"]["scale&shift"]["delta_1"] == 1.0
    assert s["pose"]["ate"] == pytest.approx(0.0, abs=1e-9) and s["pose"]["auc_30"] == 1.0
    assert s["tracks"]["median"]["overall"]["average_jaccard"] == 1.0
    assert s["world_tracks"]["overall"]["epe"] == pytest.approx(0.0, abs=1e-12)
    assert s["pointcloud"]["l1"] == pytest.approx(0.0, abs=1e-9)
    assert len(run.per_sequence) == 2 and run.per_sequence[1]["name"] == "clip1"


def test_unknown_scale_is_aligned_away():
    run = run_benchmark([make_clip(2)], reconstruct_clip_fn=scaled_oracle(3.0), progress=False)
    s = run.summary
    assert s["depth"]["scale"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert s["pose"]["ate"] == pytest.approx(0.0, abs=1e-9)
    assert s["pose"]["rpe_trans"] == pytest.approx(0.0, abs=1e-9)
    assert s["tracks"]["median"]["overall"]["average_jaccard"] == pytest.approx(1.0)
    assert s["world_tracks"]["overall"]["apd"] == pytest.approx(1.0)
    assert s["pointcloud"]["l1"] == pytest.approx(0.0, abs=1e-9)


def test_reconstruct_fn_receives_the_video():
    clip = make_clip(3)
    seen = []

    def reconstruct(video):
        seen.append(video.shape)
        return oracle_reconstruction(clip)

    run_benchmark([clip], reconstruct, benchmark="sintel", progress=False)
    assert seen == [clip.video.shape]
    with pytest.raises(ValueError, match="exactly one"):
        run_benchmark([clip], progress=False)


def test_tapvid3d_sources_and_degenerate_pose_json(tmp_path):
    clips = [make_clip(4, source="adt"), make_clip(5, source="pstudio")]
    run = run_benchmark(clips, reconstruct_clip_fn=oracle_reconstruction, benchmark="tapvid3d",
                        progress=False).to_dict()
    assert set(run["summary"]["tracks"]["median"]["per_source"]) == {"adt", "pstudio"}
    assert "depth" not in run["summary"] and "pose" not in run["summary"]
    assert set(run["summary"]["world_tracks"]["per_source"]) == {"adt", "pstudio"}
    md = markdown_report([run])
    assert "ADT AJ↑" in md and "PStudio OA↑" in md and "100.0" in md
    assert "World-coordinate 3D tracking" in md and "PStudio EPE↓" in md
    clips[0].meta = {"world": "camera"}  # plain TAPVid-3D: no extrinsics, no world metrics
    cam = run_benchmark(clips[:1], reconstruct_clip_fn=oracle_reconstruction,
                        benchmark="tapvid3d", progress=False)
    assert "world_tracks" not in cam.summary and "tracks" in cam.summary
    # a straight-line camera path cannot be Sim(3)-aligned: flagged, NaN -> null in JSON
    line = run_benchmark([make_clip(6, straight=True)], reconstruct_clip_fn=oracle_reconstruction,
                         progress=False).to_dict()
    assert line["summary"]["pose"]["degenerate_sequences"] == 1
    json_path, md_path = write_results(line, tmp_path)
    data = json.loads(json_path.read_text())
    assert data["per_sequence"][0]["pose"]["ate"] is None
    assert "AbsRel↓ (S)" in md_path.read_text()


def test_missing_dataset_gives_layout(tmp_path, capsys):
    with pytest.raises(DatasetNotFoundError, match="ROOT/adt"):
        load_clips("tapvid3d", tmp_path / "nope")
    args = add_eval_arguments(argparse.ArgumentParser()).parse_args(
        ["--benchmark", "sintel", "--root", str(tmp_path / "nope")])
    assert run_eval(args) == 2
    assert "camdata_left" in capsys.readouterr().err
    with pytest.raises(ValueError, match="benchmark"):
        load_clips("bogus", tmp_path)


def test_cli_generic_with_oracle(tmp_path, monkeypatch, capsys):
    (tmp_path / "data" / "a").mkdir(parents=True)
    (tmp_path / "data" / "b").mkdir()
    monkeypatch.setattr(folder, "read_folder", lambda path: make_clip(7 if path.name == "a" else 8))
    args = add_eval_arguments(argparse.ArgumentParser()).parse_args(
        ["--benchmark", "generic", "--root", str(tmp_path / "data"), "--model", "oracle",
         "--out", str(tmp_path / "out"), "--no-progress"])
    assert run_eval(args) == 0
    data = json.loads((tmp_path / "out" / "generic.json").read_text())
    assert [s["name"] for s in data["per_sequence"]] == ["clip7", "clip8"]
    assert data["summary"]["depth"]["scale"]["delta_1"] == 1.0
    assert "Benchmark `generic`" in capsys.readouterr().out
    args.static_tracks, args.out = True, str(tmp_path / "still")
    assert run_eval(args) == 0
    still = json.loads((tmp_path / "still" / "generic.json").read_text())
    assert still["method"] == "oracle static tracks"
    assert still["summary"]["depth"]["scale"]["delta_1"] == 1.0
    moving = data["summary"]["tracks"]["median"]["overall"]["average_pts_within_thresh"]
    assert still["summary"]["tracks"]["median"]["overall"]["average_pts_within_thresh"] < moving


def test_static_tracks_hold_each_query_frame_point():
    clip = make_clip(11, t=5, n=6)
    clip.track_queries[:, 0] = [0, 1, 2, 3, 4, 2]
    oracle = oracle_reconstruction(clip)
    still = static_tracks(oracle)
    tracks = still.track(clip.track_queries)
    c2w = np.linalg.inv(clip.world_to_cam)
    for n, q in enumerate([0, 1, 2, 3, 4, 2]):
        start = clip.world_to_cam[q] @ np.append(clip.tracks_3d[n, q], 1.0)
        for t in range(5):
            assert tracks.points_cam[n, t] == pytest.approx(start[:3])
            assert tracks.points_world[n, t] == pytest.approx((c2w[t] @ start)[:3])
    assert tracks.visibility == pytest.approx(clip.visibility.astype(float))
    baseline = static_baseline_reconstruction(clip).track(clip.track_queries)
    assert tracks.points_cam == pytest.approx(baseline.points_cam)
    assert still.depth is oracle.depth and still.cam_to_world is oracle.cam_to_world


def test_resize_and_unproject():
    ramp = np.tile(np.arange(4.0), (1, 2, 1))  # (1, 2, 4)
    up = resize_bilinear(ramp, 2, 8)
    assert up[0, 0] == pytest.approx([0, 0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.0])
    clip = make_clip(9)
    pts = unproject(clip.depth.astype(np.float64), clip.intrinsics, np.eye(4)[None].repeat(4, 0))
    uv = pts[..., :2] / pts[..., 2:] * 20.0 + [8.0, 6.0]
    assert uv[0, 3, 5] == pytest.approx([5.5, 3.5])  # pixel (x=5, y=3) centre
    assert pts[..., 2] == pytest.approx(clip.depth)


def test_benchmark_registry():
    assert BENCHMARKS["sintel"].depth_preset == "sintel"
    assert not BENCHMARKS["tapvid3d"].eval_pose
    assert not BENCHMARKS["synthetic"].needs_root


def test_camera_world_clips_skip_world_metrics():
    clip = make_clip(10)
    clip.meta = {"world": "camera"}
    run = run_benchmark([clip], reconstruct_clip_fn=oracle_reconstruction, progress=False)
    assert "pose" not in run.summary and "pointcloud" not in run.summary
    assert "world_tracks" not in run.summary and "tracks" in run.summary


def test_synthetic_loader_uses_test_seeds(monkeypatch):
    fake = types.ModuleType("d4rt.data.synthetic")
    fake.split_seeds = lambda split: range(2_000_000, 3_000_000) if split == "test" else None
    fake.SyntheticConfig = lambda **kwargs: "config"
    fake.generate = lambda config, seed: (config, seed)
    pkg = types.ModuleType("d4rt.data")
    pkg.synthetic = fake
    monkeypatch.setitem(sys.modules, "d4rt.data", pkg)
    monkeypatch.setitem(sys.modules, "d4rt.data.synthetic", fake)
    clips, n = load_clips("synthetic", None)
    assert n == 16 and next(iter(clips)) == ("config", 2_000_000)
    clips, n = load_clips("synthetic", None, max_clips=3)
    assert [c[1] for c in clips] == [2_000_000, 2_000_001, 2_000_002]


def test_tapvid3d_loader_groups_by_source_folder(tmp_path, monkeypatch):
    for src in ("adt", "pstudio"):
        (tmp_path / src).mkdir()
        (tmp_path / src / f"{src}_0.npz").write_bytes(b"")
    monkeypatch.setattr(tapvid3d, "read_tapvid3d", lambda path: SimpleNamespace(name=path.stem, source="tapvid3d"))
    clips, n = load_clips("tapvid3d", tmp_path)
    assert n == 2 and [c.source for c in clips] == ["adt", "pstudio"]


def test_sintel_depth_reads_every_sequence_and_pose_the_published_14(tmp_path, monkeypatch):
    """Issue #34: video depth (CUT3R / MonST3R ``full_seq``) is scored on all of the training
    set, camera pose on the 14 of MonST3R's eval_metadata.py; the depth benchmarks used to
    keep only the 14."""
    from d4rt.eval.benchmarks import SINTEL_SEQUENCES, SINTEL_TRAINING_SEQUENCES

    present = ["alley_1", "alley_2", "bamboo_1", "market_6", "temple_3"]
    monkeypatch.setattr(sintel, "list_sintel", lambda root: present)
    monkeypatch.setattr(sintel, "read_sintel", lambda root, seq, **kw: seq)
    for name in ("sintel", "highres_no_patch", "highres_input_default", "highres_original_original"):
        for every in (False, True):
            clips, n = load_clips(name, tmp_path, all_sequences=every)
            assert n == 5 and list(clips) == present, name
    clips, n = load_clips("sintel_pose", tmp_path)
    assert n == 3 and list(clips) == ["alley_2", "market_6", "temple_3"]
    clips, n = load_clips("sintel_pose", tmp_path, all_sequences=True)
    assert n == 5 and list(clips) == present
    assert len(SINTEL_SEQUENCES) == 14 and set(SINTEL_SEQUENCES) < set(SINTEL_TRAINING_SEQUENCES)
    assert len(SINTEL_TRAINING_SEQUENCES) == 23 and "alley_1" not in SINTEL_SEQUENCES
    assert BENCHMARKS["sintel"].protocol_sequences == SINTEL_TRAINING_SEQUENCES
    assert BENCHMARKS["sintel_pose"].protocol_sequences == SINTEL_SEQUENCES
    assert not BENCHMARKS["sintel"].eval_pose and not BENCHMARKS["sintel_pose"].eval_depth


def test_pose_auc_under_both_protocols_and_one_frame_clip():
    from d4rt.eval import pose

    clips = [make_clip(11, t=6), make_clip(12, t=6)]

    def noisy(clip):
        rec = oracle_reconstruction(clip)
        rng = np.random.default_rng(len(clip.name) + int(clip.name[-2:]))
        c2w = rec.cam_to_world.copy()
        for k in range(1, len(c2w)):
            c2w[k, :3, :3] = _rot_z(rng.normal(0, 0.2)) @ c2w[k, :3, :3]
            c2w[k, :3, 3] += rng.normal(0, 0.05, 3)
        rec.cam_to_world = c2w
        return rec

    run = run_benchmark(clips, reconstruct_clip_fn=noisy, progress=False)
    pooled = {}
    for protocol, suffix in (("vggt", ""), ("mapanything", "_mapanything")):
        r = np.concatenate([p["pose_pairs"][protocol]["rot_deg"] for p in run.per_sequence])
        t = np.concatenate([p["pose_pairs"][protocol]["trans_deg"] for p in run.per_sequence])
        assert len(r) == 2 * 15
        for tau in (5, 15, 30):
            assert run.summary["pose"][f"auc_{tau}{suffix}"] == pose.pose_auc(r, t, tau)
        pooled[protocol] = t  # (rotations about z commute: equal rotation errors)
    assert not np.allclose(pooled["vggt"], pooled["mapanything"], atol=1e-3)
    one = make_clip(13, t=1)
    s1 = run_benchmark([one], reconstruct_clip_fn=oracle_reconstruction, progress=False).summary
    assert s1["pose"]["degenerate_sequences"] == 1 and np.isnan(s1["pose"]["auc_30"])


def test_model_runs_decode_only_the_maps_a_benchmark_scores(monkeypatch):
    import d4rt.model
    import d4rt.pipeline
    from d4rt.eval import cli as eval_cli

    assert eval_cli.maps_for(BENCHMARKS["synthetic"]) == ("depth", "points")
    assert eval_cli.maps_for(BENCHMARKS["sintel"]) == ("depth", "points")
    assert eval_cli.maps_for(BENCHMARKS["tapvid3d"]) == ()
    seen = []
    record = SimpleNamespace(cam_to_world=np.eye(4)[None], intrinsics=None, depth=None, points=None)
    scene = SimpleNamespace(reconstruct=lambda: record, track=lambda points: "tracks",
                            options=SimpleNamespace(map_sampling="dense"), map_queries=7)

    def encode(video, model, **kw):
        seen.append(kw)
        return scene

    monkeypatch.setattr(d4rt.pipeline, "encode", encode)
    monkeypatch.setattr(d4rt.model, "load_model", lambda path, device: None)
    clip = SimpleNamespace(video=np.zeros((2, 16, 16, 3), np.uint8))
    answers = eval_cli._model_clip_fn(None, outputs=())(clip)
    with_maps = eval_cli._model_clip_fn(None, outputs=("depth",))(clip)
    assert seen[0]["maps"] is False and "outputs" not in seen[0]
    assert seen[1]["outputs"] == ("depth",) and seen[1]["resolution"] == "original"
    assert answers.cam_to_world is record.cam_to_world and answers.track(None) == "tracks"  # the scene's
    assert answers.maps is None and with_maps.maps == {"sampling": "dense", "queries": 7}
