"""``d4rt eval --map-sampling adaptive`` (issue #35): every map decode of the run is adaptive
(the high-resolution configurations ③ ④ at every original pixel, ② on the encoder's grid),
scored as the dense run with fewer queries, kept apart from dense scores in the score cache,
and said under the tables. The "model" is an oracle decoding a synthetic clip's exact labels,
written in Sintel's layout."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from eval_layouts import write_sintel_frames

from d4rt.data import synthetic
from d4rt.eval.benchmarks import BENCHMARKS
from d4rt.eval.cli import _model_clip_fn, _provenance, add_eval_arguments, main, run_eval
from d4rt.testing import OracleModel

T, H, W = 4, 48, 64
HIGHRES = "highres_original_original"


def eval_args(*argv) -> argparse.Namespace:
    return add_eval_arguments(argparse.ArgumentParser()).parse_args([*map(str, argv), "--no-progress"])


@pytest.fixture(scope="module")
def clip():
    return synthetic.generate(synthetic.SyntheticConfig(num_frames=T, height=H, width=W, num_tracks=0), 3)


@pytest.fixture(scope="module")
def data(clip, tmp_path_factory):
    """DATA/sintel/: the clip as Sintel sequence alley_2."""
    root = tmp_path_factory.mktemp("data")
    write_sintel_frames(root / "sintel", "alley_2", clip.video, clip.depth, clip.intrinsics, clip.world_to_cam)
    return root


@pytest.fixture
def oracle(clip, monkeypatch):
    """``--model exact``: the oracle of the clip, of input size 16 (②'s grid: 16x16)."""
    model = OracleModel(clip)
    model.config.image_size, model.config.local_patch = 16, True
    monkeypatch.setattr("d4rt.model.load_model", lambda name, device=None: model)
    return model


def run_highres(data, out, *argv, capsys=None) -> dict:
    """The summary of ``d4rt eval --benchmark highres_original_original`` into ``out``."""
    assert run_eval(eval_args("--benchmark", HIGHRES, "--root", data / "sintel", "--model", "exact",
                              "--out", out, *argv)) == 0
    return json.loads((out / f"{HIGHRES}.json").read_text())["summary"]


def test_adaptive_highres_scores_as_dense_with_fewer_queries(data, oracle, tmp_path):
    dense = run_highres(data, tmp_path / "dense")
    asked = oracle.queries_decoded
    adaptive = run_highres(data, tmp_path / "adaptive", "--map-sampling", "adaptive")
    assert dense["maps"] == {"sampling": "dense", "queries": T * H * W}  # depth only: one query per pixel
    assert adaptive["maps"]["sampling"] == "adaptive" and adaptive["maps"]["tolerance"] == 0.002
    assert adaptive["maps"]["queries"] < dense["maps"]["queries"] / 2
    assert oracle.queries_decoded - asked < asked  # the model was asked fewer (cameras included)
    for alignment in ("scale", "scale&shift"):
        assert dense["depth"][alignment]["abs_rel"] == pytest.approx(0, abs=1e-4)  # SS: its fit's float32 residue
        assert adaptive["depth"][alignment]["abs_rel"] == pytest.approx(  # well within the tolerance
            dense["depth"][alignment]["abs_rel"], abs=2e-4)
        assert dense["depth_boundaries"][alignment]["frames"] == adaptive["depth_boundaries"][alignment]["frames"]
        assert adaptive["depth_boundaries"][alignment]["pdbe_acc"] == pytest.approx(
            dense["depth_boundaries"][alignment]["pdbe_acc"], abs=0.05)
    md = (tmp_path / "adaptive" / f"{HIGHRES}.md").read_text()
    assert f"exact: maps adaptive, tolerance 0.002, {adaptive['maps']['queries']:,} queries" in md
    assert f"exact: maps dense, {T * H * W:,} queries" in (tmp_path / "dense" / f"{HIGHRES}.md").read_text()


def test_the_score_cache_keeps_dense_and_adaptive_apart(data, oracle, tmp_path, capsys):
    out = tmp_path / "out"
    dense = run_highres(data, out)
    adaptive = run_highres(data, out, "--map-sampling", "adaptive")
    assert adaptive["resumed_sequences"] == 0 and adaptive["maps"]["queries"] < dense["maps"]["queries"]
    again = run_highres(data, out, "--map-sampling", "adaptive", "--map-tolerance", "0.002")  # the default, said
    assert again["resumed_sequences"] == 1 and again["maps"] == adaptive["maps"] and again["depth"] == adaptive["depth"]
    assert run_highres(data, out)["resumed_sequences"] == 1  # the dense scores are still there
    looser = run_highres(data, out, "--map-sampling", "adaptive", "--map-tolerance", "0.05")
    assert looser["resumed_sequences"] == 0 and looser["maps"]["tolerance"] == 0.05
    assert len(list((out / "cache" / HIGHRES).iterdir())) == 3
    # a tracking-only benchmark decodes no map: its scores are shared by both samplings
    dense_args, adaptive_args = eval_args("--benchmark", "tapvid3d"), eval_args("--benchmark", "tapvid3d",
                                                                                "--map-sampling", "adaptive")
    assert _provenance(dense_args, BENCHMARKS["tapvid3d"]) == _provenance(adaptive_args, BENCHMARKS["tapvid3d"])
    assert _provenance(dense_args, BENCHMARKS["sintel"]) != _provenance(adaptive_args, BENCHMARKS["sintel"])


def test_the_suite_decodes_every_map_adaptively_and_says_so(data, oracle, tmp_path):
    assert run_eval(eval_args("--suite", "paper", "--data", data, "--model", "exact", "--reference", "none",
                              "--map-sampling", "adaptive", "--out", tmp_path)) == 0
    tables = json.loads((tmp_path / "paper_tables.json").read_text())["tables"]
    maps = tables["high_resolution"]["maps"]
    assert sorted(maps) == ["highres_input_default", "highres_input_original", "highres_original_original"]
    assert all(m["sampling"] == "adaptive" for m in maps.values())
    assert maps["highres_input_default"]["queries"] < T * 16 * 16  # ② on the encoder's grid, adaptive too
    assert tables["video_depth"]["maps"]["sintel"]["sampling"] == "adaptive"  # and every other depth map
    md = (tmp_path / "paper_tables.md").read_text()
    assert f"maps highres_input_default: adaptive, tolerance 0.002, {maps['highres_input_default']['queries']:,}" in md


@pytest.mark.parametrize("argv, message", [
    (["--map-tolerance", "2"], "argument --map-tolerance: map_tolerance must be a number in (0, 1)"),
    (["--map-tolerance", "tight"], "argument --map-tolerance: could not convert string to float"),
    (["--map-sampling", "sparse"], "argument --map-sampling: invalid choice: 'sparse'"),
])
def test_bad_map_options_are_one_error_naming_the_argument(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--benchmark", HIGHRES, "--model", "oracle", "--out", str(tmp_path / "out"), *argv])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err and err.count("error:") == 1
    assert not (tmp_path / "out").exists()


def test_the_python_entry_takes_options_validation(clip):
    method = _model_clip_fn(OracleModel(clip), "cpu", outputs=("depth",),
                            decoding={"map_sampling": "adaptive", "map_tolerance": 1.5})
    with pytest.raises(ValueError, match=r"map_tolerance must be a number in \(0, 1\)"):
        method(clip)
    answers = _model_clip_fn(OracleModel(clip), "cpu", outputs=("depth",),
                             decoding={"map_sampling": "adaptive", "map_tolerance": 0.01})(clip)
    assert answers.maps["tolerance"] == 0.01 and answers.maps["queries"] < T * H * W
    np.testing.assert_allclose(answers.depth, clip.depth, rtol=0.01)
