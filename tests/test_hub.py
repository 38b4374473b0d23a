"""Weights by name (d4rt.model.hub): a Hub cache built on disk in huggingface_hub's own
layout from the OpenD4RT fixture (../shared/fixtures/opend4rt), offline mode, a local
HTTP endpoint for the re-fetch of a corrupt file; no network."""

from __future__ import annotations

import hashlib
import http.server
import io
import os
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from d4rt import cli
from d4rt.model import D4RT, D4RTConfig, hub, pretrained
from d4rt.types import Queries
from shared_paths import opend4rt_fixture_dir

hf = pytest.importorskip("huggingface_hub")
import huggingface_hub.constants  # noqa: E402

REPO = "fixture-org/opend4rt-tiny"
FOLDER = "checkpoints/tiny"
COMMIT = "0123456789abcdef0123456789abcdef01234567"
HEADS = {"points": "xyz_3d", "uv": "uv_2d", "normal": "normal", "visibility": "visibility",
         "displacement": "displacement", "confidence": "confidence"}



def _etag(data: bytes, lfs: bool) -> str:
    """The Hub's ETag: sha256 for LFS files, git's blob sha1 otherwise."""
    if lfs:
        return hashlib.sha256(data).hexdigest()
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def _release_files() -> dict[str, bytes]:
    """OpenD4RT's release layout: <folder>/opend4rt.ckpt (a training pickle) + model.yaml."""
    folder = opend4rt_fixture_dir()
    buffer = io.BytesIO()
    state = load_file(str(folder / "opend4rt_tiny_state_dict.safetensors"))
    torch.save({"model": state, "step": 7, "optimizer": {"lr": 1e-4}}, buffer)
    return {f"{FOLDER}/opend4rt.ckpt": buffer.getvalue(),
            f"{FOLDER}/model.yaml": (folder / "opend4rt_tiny_model.yaml").read_bytes()}


def write_hub_cache(cache: Path, repo_id: str, files: dict[str, bytes], corrupt: str | None = None) -> Path:
    """models--org--name/{refs/main, blobs/<etag>, snapshots/<commit>/<file> -> blob};
    ``corrupt``: that file's blob holds damaged bytes under its true hash name."""
    repo = cache / f"models--{repo_id.replace('/', '--')}"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(COMMIT)
    for name, data in files.items():
        etag = _etag(data, lfs=not name.endswith((".yaml", ".json")))
        blob = repo / "blobs" / etag
        blob.parent.mkdir(parents=True, exist_ok=True)
        blob.write_bytes(data[:-100] + bytes(100) if name == corrupt else data)
        pointer = repo / "snapshots" / COMMIT / name
        pointer.parent.mkdir(parents=True, exist_ok=True)
        pointer.symlink_to(os.path.relpath(blob, pointer.parent))
    return repo


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty Hub cache, offline mode on, and a known name "tiny-test" for REPO/FOLDER."""
    root = tmp_path / "hub"
    root.mkdir()
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(root))
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setitem(hub.RELEASES, "tiny-test", hub.Release("tiny-test", REPO, FOLDER, 8, 0.003, "fixture"))
    return root


@pytest.fixture
def conversions(monkeypatch):
    """Counts the OpenD4RT -> d4rt conversions done by from_pretrained."""
    calls = []
    convert = pretrained.convert_opend4rt

    def counting(*args, **kwargs):
        calls.append(args[0])
        return convert(*args, **kwargs)

    monkeypatch.setattr(pretrained, "convert_opend4rt", counting)
    return calls


def _assert_fixture_outputs(model):
    folder = opend4rt_fixture_dir()
    inputs, outputs = np.load(folder / "inputs.npz"), np.load(folder / "outputs.npz")
    video = torch.from_numpy(inputs["video"]).permute(0, 1, 3, 4, 2)
    scene = model.encode(video, aspect_ratio=inputs["aspect_ratio"][:, 0])
    uv = np.stack([inputs["query_u"], inputs["query_v"]], axis=-1)
    queries = Queries(torch.from_numpy(uv), *(torch.from_numpy(inputs[f"query_{k}"])
                                               for k in ("t_src", "t_tgt", "t_cam")))
    raw = model.decode(scene, queries, raw=True, uv_convention="align_corners")
    for ours, theirs in HEADS.items():
        np.testing.assert_allclose(raw[ours].numpy(), outputs[f"raw_{theirs}"], atol=5e-6, rtol=0)


def test_load_by_repo_id_and_short_name_offline(cache, conversions):
    repo = write_hub_cache(cache, REPO, _release_files())
    model = D4RT.from_pretrained(f"{REPO}/{FOLDER}", device="cpu")
    _assert_fixture_outputs(model)
    assert len(conversions) == 1
    converted = list((repo / "d4rt" / "converted").iterdir())
    assert len(converted) == 1 and hub.is_d4rt_dir(converted[0])
    again = D4RT.from_pretrained("tiny-test", device="cpu")  # same files: no second conversion
    _assert_fixture_outputs(again)
    D4RT.from_pretrained(f"{REPO}/{FOLDER}/opend4rt.ckpt", device="cpu")
    assert len(conversions) == 1
    assert hub.converted_folder(hub.RELEASES["tiny-test"]) == converted[0]


def test_d4rt_format_repo_and_revision(cache, tmp_path):
    model = D4RT(D4RTConfig.preset("tiny")).eval()
    model.save_pretrained(tmp_path / "ckpt")
    files = {name: (tmp_path / "ckpt" / name).read_bytes() for name in hub.D4RT_FILES}
    write_hub_cache(cache, "fixture-org/d4rt-tiny", files)
    loaded = D4RT.from_pretrained("fixture-org/d4rt-tiny", device="cpu", revision=COMMIT)
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value)
    with pytest.raises(ValueError, match="no d4rt"):  # a branch that was never cached
        D4RT.from_pretrained("fixture-org/d4rt-tiny", device="cpu", revision="v2")


def test_local_opend4rt_checkpoint_converted_on_the_fly(tmp_path, conversions):
    for name, data in _release_files().items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(data)
    _assert_fixture_outputs(D4RT.from_pretrained(tmp_path / FOLDER, device="cpu"))
    _assert_fixture_outputs(D4RT.from_pretrained(tmp_path / FOLDER / "opend4rt.ckpt", device="cpu"))
    assert conversions == []  # in memory, nothing cached for local files


def test_dtype_bfloat16_loads_bf16_weights(tmp_path):
    D4RT(D4RTConfig.preset("tiny")).save_pretrained(tmp_path / "c")
    model = D4RT.from_pretrained(tmp_path / "c", device="cpu", dtype=torch.bfloat16)
    assert {p.dtype for p in model.parameters()} == {torch.bfloat16}
    assert not any(t.is_meta for t in [*model.parameters(), *model.buffers()])
    video = torch.randint(0, 256, (4, 40, 56, 3), dtype=torch.uint8)
    scene = model.encode(video, autocast=True)
    q = Queries(torch.rand(10, 2), torch.zeros(10, dtype=torch.long), torch.ones(10, dtype=torch.long),
                torch.zeros(10, dtype=torch.long))
    assert torch.isfinite(model.decode(scene, q, autocast=True).points).all()
    with pytest.raises(ValueError, match="dtype"):
        D4RT.from_pretrained(tmp_path / "c", device="cpu", dtype=torch.int8)


def test_errors_name_what_to_do(cache, monkeypatch, tmp_path):
    with pytest.raises(ValueError, match="opend4rt-32, opend4rt-48"):
        D4RT.from_pretrained("opend4rt-64")
    with pytest.raises(ValueError, match="not cached"):
        D4RT.from_pretrained("opend4rt-48", device="cpu")
    with pytest.raises(ValueError, match="local path"):
        D4RT.from_pretrained(tmp_path, device="cpu", revision="main")
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)
    with pytest.raises(ImportError, match=r'pip install "d4rt-recon\[hub\]"') as err:
        D4RT.from_pretrained("opend4rt-48", device="cpu")
    assert "\n" not in str(err.value)
    assert cli.main(["weights", "list"]) == 0


def test_corrupt_cached_file_is_removed_never_loaded_offline(cache, conversions):
    repo = write_hub_cache(cache, REPO, _release_files(), corrupt=f"{FOLDER}/opend4rt.ckpt")
    with pytest.raises(ValueError, match="corrupt"):
        D4RT.from_pretrained("tiny-test", device="cpu")
    assert conversions == []
    assert not (repo / "snapshots" / COMMIT / FOLDER / "opend4rt.ckpt").exists()


class _Hub(http.server.BaseHTTPRequestHandler):
    """Serves /{repo}/resolve/{revision}/{file} with the Hub's headers (ETag, X-Repo-Commit)."""

    files: dict[str, bytes] = {}
    gets: list[str] = []

    def _reply(self, body: bool):
        prefix = f"/{REPO}/resolve/"
        name = self.path[len(prefix):].split("/", 1)[-1] if self.path.startswith(prefix) else None
        data = self.files.get(name)
        if data is None:
            self.send_response(404)
            self.send_header("X-Error-Code", "EntryNotFound")
            self.send_header("X-Repo-Commit", COMMIT)
            self.end_headers()
            return
        self.send_response(200)
        self.send_header("ETag", f'"{_etag(data, lfs=not name.endswith(".yaml"))}"')
        self.send_header("X-Repo-Commit", COMMIT)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        if body:
            self.gets.append(name)
            self.wfile.write(data)

    def do_HEAD(self):  # noqa: N802
        self._reply(body=False)

    def do_GET(self):  # noqa: N802
        self._reply(body=True)

    def log_message(self, *args):
        pass


def test_corrupt_download_is_fetched_again(cache, monkeypatch, conversions):
    files = _release_files()
    write_hub_cache(cache, REPO, files, corrupt=f"{FOLDER}/opend4rt.ckpt")
    _Hub.files, _Hub.gets = files, []
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Hub)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}"
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", False)
    monkeypatch.setattr(huggingface_hub.constants, "ENDPOINT", url)
    monkeypatch.setattr(huggingface_hub.constants, "HUGGINGFACE_CO_URL_TEMPLATE",
                        url + "/{repo_id}/resolve/{revision}/{filename}")
    try:
        model = D4RT.from_pretrained("tiny-test", device="cpu")
    finally:
        server.shutdown()
    assert _Hub.gets == [f"{FOLDER}/opend4rt.ckpt"]  # only the damaged file, once
    assert len(conversions) == 1
    _assert_fixture_outputs(model)


def test_weights_cli_list_and_download(cache, capsys, conversions):
    assert cli.main(["weights", "list"]) == 0
    out = capsys.readouterr().out
    assert "opend4rt-48" in out and "Lijiaxin0111/OpenD4RT" in out and "tiny-test" in out
    assert "not cached" in out
    write_hub_cache(cache, REPO, _release_files())
    assert cli.main(["weights", "download", "tiny-test"]) == 0
    assert len(conversions) == 1
    assert cli.main(["weights", "list"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("tiny-test"))
    assert "converted" in line
    assert cli.main(["weights", "download", "nope"]) == 1


def test_bf16_reads_tensor_by_tensor_and_matches_a_plain_cast(tmp_path):
    from safetensors.torch import load_file, save_file

    from d4rt.model.weights_file import read_safetensors

    state = {"a": torch.randn(3, 4), "b": torch.arange(5), "c": torch.randn(2, dtype=torch.float64),
             "empty": torch.zeros(0)}
    save_file(state, str(tmp_path / "w.safetensors"))
    read = read_safetensors(tmp_path / "w.safetensors", torch.bfloat16)
    plain = load_file(str(tmp_path / "w.safetensors"))
    assert set(read) == set(state)
    for key, value in plain.items():
        expected = value.to(torch.bfloat16) if value.is_floating_point() else value
        assert read[key].dtype == expected.dtype and torch.equal(read[key], expected), key
