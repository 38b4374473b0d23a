"""precision="auto" | "fp32" | "bf16" | "int8" (d4rt.pipeline.precision): the hardware's fast
paths from the CPU flags / CUDA, the accuracy gate of the probe (a path that breaks it is
not picked), the fastest passing path taken, the cache, autocast's old meaning, int8's
layers and the record of what was picked."""

import types

import numpy as np
import pytest
import torch

import d4rt
from d4rt import device as devices
from d4rt.model import D4RT, D4RTConfig
from d4rt.model.quantize import int8_available, quantizable, quantize_int8
from d4rt.pipeline import precision as precisions
from d4rt.pipeline.options import Options

CPU = torch.device("cpu")


def micro_model(seed: int = 0) -> D4RT:
    torch.manual_seed(seed)
    return D4RT(D4RTConfig.preset("tiny", image_size=32, max_frames=8, enc_dim=64, enc_heads=2, enc_mlp_dim=128,
                                  dec_dim=64, dec_heads=2, dec_mlp_dim=128)).eval()


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty precision cache (memory and disk) in tmp_path."""
    monkeypatch.setenv("D4RT_CACHE", str(tmp_path))
    monkeypatch.setattr(precisions, "_memory", {})
    return tmp_path / "precision.json"


def fake_rec(depth_scale: float = 1.0, degrees: float = 0.0):
    """A record with what errors() reads: depth (2,4,4) and world_to_cam (2,4,4) rotated by ``degrees``."""
    a = np.radians(degrees)
    w2c = np.stack([np.eye(4)] * 2)
    w2c[1, :2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return types.SimpleNamespace(depth=np.full((2, 4, 4), 2.0) * depth_scale, world_to_cam=w2c)


@pytest.mark.parametrize("flags, kinds", [
    ({"avx", "avx2", "fma"}, ()),                              # this machine: bf16 emulated, no VNNI
    ({"avx2", "avx_vnni"}, ("int8",)),
    ({"avx512f", "avx512_vnni"}, ("int8",)),
    ({"avx512_bf16", "avx512_vnni"}, ("bf16", "int8")),
    ({"amx_bf16", "amx_int8", "amx_tile"}, ("bf16", "int8")),
])
def test_fast_kinds_follow_the_cpu_flags(monkeypatch, flags, kinds):
    monkeypatch.setattr(devices, "cpu_flags", lambda: frozenset(flags))
    assert devices.fast_kinds(CPU) == kinds
    assert devices.default_autocast(CPU) == ("bf16" in kinds)


@pytest.mark.parametrize("bf16", [True, False])
def test_fast_kinds_on_cuda(monkeypatch, bf16):
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: bf16)
    monkeypatch.setattr(devices, "cpu_flags", lambda: frozenset({"amx_int8"}))  # the GPU's, not the CPU's
    assert devices.fast_kinds(torch.device("cuda")) == (("bf16",) if bf16 else ())


def test_requested_keeps_autocast_meaning_and_refuses_contradictions():
    assert precisions.requested(None, None) == "auto"
    assert precisions.requested(None, True) == "bf16" and precisions.requested("auto", False) == "fp32"
    assert precisions.requested("int8", False) == "int8" and precisions.requested("bf16", True) == "bf16"
    for precision, autocast in (("bf16", False), ("fp32", True), ("int8", True)):
        with pytest.raises(ValueError, match="contradicts"):
            Options(precision=precision, autocast=autocast)
    with pytest.raises(ValueError, match="precision must be one of"):
        Options(precision="fp16")


def test_auto_without_fast_hardware_is_fp32_and_probes_nothing(monkeypatch, fresh_cache):
    monkeypatch.setattr(precisions, "fast_kinds", lambda device: ())

    def measure(kind):
        raise AssertionError("probed")

    choice = precisions.choose(micro_model(), CPU, measure=measure)
    assert choice.precision == "fp32" and "auto" in choice.reason and not fresh_cache.exists()
    assert precisions.choose(micro_model(), CPU, "bf16", measure=measure).precision == "bf16"  # the override


@pytest.mark.parametrize("kinds, recs, picked", [
    # CUDA bf16: faster and within the bounds
    (("bf16",), {"fp32": (fake_rec(), 1.0), "bf16": (fake_rec(1.002, 0.01), 0.4)}, "bf16"),
    # AMX: int8 fastest and within the bounds
    (("bf16", "int8"), {"fp32": (fake_rec(), 1.0), "bf16": (fake_rec(1.001), 0.4), "int8": (fake_rec(1.005), 0.3)},
     "int8"),
    # int8 fastest but its depth is 2 % off: the gate rejects it
    (("bf16", "int8"), {"fp32": (fake_rec(), 1.0), "bf16": (fake_rec(1.001), 0.4), "int8": (fake_rec(1.02), 0.3)},
     "bf16"),
    # bf16 turns a camera by 0.2°: rejected, and fp32 is kept
    (("bf16",), {"fp32": (fake_rec(), 1.0), "bf16": (fake_rec(1.0, 0.2), 0.4)}, "fp32"),
    # within the bounds but slower than fp32 (emulated): fp32
    (("bf16",), {"fp32": (fake_rec(), 1.0), "bf16": (fake_rec(1.001), 7.0)}, "fp32"),
])
def test_auto_takes_the_fastest_path_within_the_bounds(monkeypatch, fresh_cache, kinds, recs, picked):
    monkeypatch.setattr(precisions, "fast_kinds", lambda device: kinds)
    monkeypatch.setattr(precisions, "int8_available", lambda: True)
    asked = []
    choice = precisions.choose(micro_model(), CPU, measure=lambda kind: asked.append(kind) or recs[kind])
    assert choice.precision == picked and sorted(asked) == sorted(recs)
    assert choice.measured["fp32"]["seconds"] == 1.0
    failing = [k for k in kinds if not precisions.within_bounds(choice.measured[k])]
    assert choice.reason.count("OUT of bounds") == len(failing) and picked not in failing


def test_the_probe_runs_once_per_model_and_machine(monkeypatch, fresh_cache):
    monkeypatch.setattr(precisions, "fast_kinds", lambda device: ("bf16",))
    recs = {"fp32": (fake_rec(), 1.0), "bf16": (fake_rec(1.001), 0.5)}
    count = []
    measure = lambda kind: count.append(kind) or recs[kind]  # noqa: E731
    model = micro_model()
    assert precisions.choose(model, CPU, measure=measure).precision == "bf16" and len(count) == 2
    assert precisions.choose(model, CPU, measure=measure).precision == "bf16" and len(count) == 2  # memory
    monkeypatch.setattr(precisions, "_memory", {})
    again = precisions.choose(micro_model(), CPU, measure=measure)  # the same weights, read from the file
    assert again.precision == "bf16" and "cached" in again.reason and len(count) == 2 and fresh_cache.is_file()
    precisions.choose(micro_model(seed=1), CPU, measure=measure)  # other weights: probed
    monkeypatch.setattr(precisions, "machine_name", lambda device: "another machine")
    precisions.choose(model, CPU, measure=measure)  # another machine: probed
    assert len(count) == 6


def test_the_real_probe_rejects_a_broken_int8(monkeypatch, fresh_cache):
    """The probe reconstructs its clip in fp32 and int8; an int8 copy whose decoder weights
    are off by 30 % fails the gate however fast it is, and fp32 is kept."""
    def broken_int8(model):
        copy = D4RT(model.config).eval()
        copy.load_state_dict(model.state_dict())
        with torch.no_grad():
            for name, p in copy.named_parameters():
                if name.startswith("decoder") and p.dim() == 2:
                    p.mul_(1.3)
        return copy

    monkeypatch.setattr(precisions, "fast_kinds", lambda device: ("int8",))
    monkeypatch.setattr(precisions, "int8_available", lambda: True)
    monkeypatch.setattr(precisions, "quantize_int8", broken_int8)
    scene = d4rt.encode(precisions.probe_video(), micro_model(), progress=False)
    measured = scene.precision.measured
    assert set(measured) == {"fp32", "int8"} and not precisions.within_bounds(measured["int8"])
    int8 = measured["int8"]
    assert int8["depth"] > precisions.DEPTH_BOUND or int8["pose_deg"] > precisions.POSE_BOUND_DEG
    assert scene.options.precision == "fp32" and "int8" in scene.precision.reason and not scene.options.autocast


def test_precision_is_recorded_and_autocast_still_works():
    video = precisions.probe_video()
    rec = d4rt.reconstruct(video, micro_model(), precision="fp32", resolution=(6, 8), outputs=("depth",),
                           progress=False)
    assert rec.metadata["precision"] == "fp32"
    scene = d4rt.encode(video, micro_model(), autocast=True, progress=False)
    assert scene.options.precision == "bf16" and scene.options.autocast is True
    assert scene.precision.line() == "d4rt: precision bf16 (asked for)"


def test_int8_refused_for_a_model_that_is_not_a_d4rt():
    from d4rt.testing import OracleModel

    with pytest.raises(ValueError, match="int8"):
        precisions.choose(OracleModel.__new__(OracleModel), None, "int8")


@pytest.mark.skipif(not int8_available(), reason="torchao (the int8 extra) is not installed")
def test_int8_quantizes_the_encoder_and_decoder_linears_and_keeps_the_heads():
    model = micro_model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    quantized = quantize_int8(model)
    kinds = {name: type(m.weight).__name__ for name, m in quantized.named_modules() if isinstance(m, torch.nn.Linear)}
    wide = [name for name, m in model.named_modules() if quantizable(name, m)]
    assert wide and any(n.startswith("encoder") for n in wide) and any(n.startswith("decoder") for n in wide)
    assert all(kinds[n] == "Int8Tensor" for n in wide)
    assert kinds["heads.proj"] == "Parameter" and not any(n.startswith("heads") for n in wide)
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in before.items())  # the original untouched
    rec = d4rt.reconstruct(precisions.probe_video(), model, precision="int8", resolution=(6, 8),
                           outputs=("depth",), progress=False)
    assert rec.metadata["precision"] == "int8" and np.isfinite(rec.depth).all()
