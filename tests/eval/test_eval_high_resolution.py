"""The high-resolution decoding ablation (benchmarks ``highres_*``): each configuration
decodes on the grid and from the patches it names (through the CLI's method), the encoder
grid's depth is upsampled to the ground truth, aligned and clipped as its AbsRel for PDBE,
and PDBE averages over every scored frame. ① (the no-patch model): test_eval_protocols.py."""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import pytest

from d4rt.data import synthetic
from d4rt.eval import scoring
from d4rt.eval.aggregate import aggregate
from d4rt.eval.answers import Answers
from d4rt.eval.benchmarks import BENCHMARKS, DECODING_CONFIGS, ENCODER_GRID
from d4rt.eval.boundary import pdbe
from d4rt.eval.cli import _method_fns, _model_clip_fn, add_eval_arguments
from d4rt.eval.paper_tables import DECODING_LABELS, TABLES
from d4rt.eval.scoring import evaluate_clip, resize_bilinear
from d4rt.eval.suite import SUITES

SPECS = [BENCHMARKS[f"highres_{key}"] for key in DECODING_CONFIGS]


@pytest.fixture(scope="module")
def clip():
    """4 frames of 48x160: the micro checkpoint's encoder grid (32x32) is smaller."""
    return synthetic.generate(synthetic.SyntheticConfig(num_frames=4, height=48, width=160, num_tracks=0), 3)


def test_every_configuration_is_run_and_tabled():
    assert [key for key, *_ in DECODING_LABELS] == list(DECODING_CONFIGS)
    assert all(SUITES["paper"][spec.name] == "sintel" for spec in SPECS)
    table = next(t for t in TABLES if t.id == "high_resolution")
    assert {c.benchmark for c in table.columns} == {spec.name for spec in SPECS}
    assert hash(SPECS[0]) == hash(SPECS[0])  # specs stay hashable; their options read-only
    with pytest.raises(TypeError):
        SPECS[0].decoding["patches"] = "original"


def test_each_configuration_decodes_its_grid_and_patches(clip, checkpoint):
    args = add_eval_arguments(argparse.ArgumentParser()).parse_args(
        ["--benchmark", "highres_input_default", "--model", str(checkpoint), "--device", "cpu"])
    method_for = _method_fns(args)  # what `d4rt eval` runs for each benchmark
    depth = {}
    for spec in (s for s in SPECS if not s.no_patch):  # ① needs a no-patch model
        answers = method_for(spec)(clip)
        depth[spec.name] = answers.depth
        scores = evaluate_clip(clip, answers, spec)
        assert set(scores) == {"name", "source", "num_frames", "maps", "depth", "depth_boundaries"}
        for alignment in ("scale", "scale&shift"):
            assert np.isfinite(scores["depth"][alignment]["abs_rel"])
            assert scores["depth_boundaries"][alignment]["frames"] >= 1
    assert depth["highres_input_default"].shape == (4, 32, 32)  # the encoder's input grid
    assert depth["highres_input_original"].shape == depth["highres_original_original"].shape == (4, 48, 160)
    # patches from the original frames change the answers, on either grid
    assert not np.allclose(depth["highres_input_original"], depth["highres_original_original"])
    from d4rt.model import load_model

    original_encoder = _model_clip_fn(load_model(checkpoint, device="cpu"), "cpu", outputs=("depth",),
                                      decoding={"patches": "original", "resolution": ENCODER_GRID})(clip).depth
    assert not np.allclose(depth["highres_input_default"], original_encoder)


def test_pdbe_scores_the_prediction_aligned_and_clipped_as_abs_rel(clip, monkeypatch):
    seen = []
    monkeypatch.setattr(scoring, "pdbe", lambda aligned, gt, valid, **kw: seen.append(aligned) or pdbe(
        aligned, gt, valid, **kw))
    spec = BENCHMARKS["highres_input_default"]
    far = replace(clip, depth=clip.depth * np.float32(12))  # up to ~60 m, inside Sintel's 70 m range
    gt = far.depth[:, ::4, ::4].astype(np.float64)  # (4, 12, 40)
    coarse = gt * np.where(gt > 40, 1.6, 1.0)  # the far surfaces too far: aligned past 70 m, clipped
    scores = evaluate_clip(far, Answers(track=None, cam_to_world=np.tile(np.eye(4), (4, 1, 1)), depth=coarse), spec)
    up = resize_bilinear(coarse, 48, 160).astype(np.float32)
    for alignment, aligned in zip(("scale", "scale&shift"), seen, strict=True):
        fit = scores["depth"][alignment]
        expected = np.minimum(np.float32(fit["scale"]) * up + np.float32(fit["shift"]), np.float32(70))
        np.testing.assert_array_equal(aligned, expected)
        assert scores["depth_boundaries"][alignment] == pytest.approx(pdbe(expected, far.depth, far.depth < 70))
        assert 0 < scores["depth_boundaries"][alignment]["pdbe_acc"] < 10 and fit["abs_rel"] > 0
    assert all((aligned[far.depth < 70] == 70).any() for aligned in seen)  # the clip is exercised
    exact = evaluate_clip(clip, Answers(track=None, cam_to_world=np.eye(4)[None], depth=clip.depth), spec)
    for alignment in ("scale", "scale&shift"):
        assert exact["depth_boundaries"][alignment]["pdbe_acc"] == 0
        assert exact["depth"][alignment]["abs_rel"] == pytest.approx(0, abs=1e-6)


def test_pdbe_is_averaged_over_frames_not_sequences():
    def row(pdbe_acc, frames):
        return {"depth_boundaries": dict.fromkeys(("scale", "scale&shift"), {"pdbe_acc": pdbe_acc, "frames": frames})}

    rows = [row(1.0, 1), row(4.0, 3), row(float("nan"), 0)]  # no gt edge: left out
    summary = aggregate(rows, SPECS[0])["depth_boundaries"]
    assert summary["scale"] == summary["scale&shift"] == {"pdbe_acc": pytest.approx(3.25), "frames": 4}


def test_benchmark_report_prints_pdbe():
    from d4rt.eval.tables import markdown_report

    summary = {"num_sequences": 1, "depth_boundaries": {"scale": {"pdbe_acc": 1.0, "frames": 3},
                                                        "scale&shift": {"pdbe_acc": 2.0, "frames": 3}}}
    report = markdown_report([{"benchmark": "highres_input_default", "method": "m", "summary": summary}])
    assert "| Method | PDBE↓ (S) | PDBE↓ (SS) | frames |" in report and "| m | 1.000 | 2.000 | 3 |" in report
