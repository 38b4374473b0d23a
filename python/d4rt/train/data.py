"""The training stream: a weighted mixture of sources, deterministic in (seed, step, index).

Sample ``index`` of global step ``step`` depends on nothing else, so a resumed run and a
run split over any number of processes see exactly the same data ("data position" is
the step).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from d4rt.train.augment import photometric, sample_view
from d4rt.train.losses import Supervision
from d4rt.train.sampling import sample_synthetic, sample_tracks
from d4rt.types import Queries


def _single_threaded(fn, *args):
    """Run fn with one torch thread: the ray caster is several times slower with more
    threads on a busy CPU (it is a chain of small ops), while the model wants them all."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return fn(*args)
    finally:
        torch.set_num_threads(threads)


class _IndexedSource:
    """A source of ``len(self)`` clips, ``self._get(j)`` the j-th (cached by the subclass)."""

    def clip_at(self, j: int):
        return self._get(j)

    def clip(self, rng: np.random.Generator):
        return self._get(int(rng.integers(len(self))))


class SyntheticSource(_IndexedSource):
    """A pool of ``pool`` synthetic clips of one split (``train`` unless told), generated on
    first use.

    cache: optional folder where generated clips are kept (pickles named by a hash of the
    generator config and the seed), so a resumed or repeated run does not generate them
    again (≈ 0.6–2 s per clip). Only point it at folders this project wrote.
    """

    def __init__(self, config: dict | None = None, pool: int = 256, cache: str | None = None,
                 split: str = "train"):
        from d4rt.data.synthetic import SyntheticConfig, split_seeds

        cfg = dict(config or {})
        if "textures" in cfg:
            cfg["textures"] = tuple(cfg["textures"])
        self.config = SyntheticConfig(**cfg)
        self.seeds = split_seeds(split)
        if not 1 <= pool <= len(self.seeds):
            raise ValueError(f"synthetic pool must be in [1, {len(self.seeds)}], got {pool}")
        self.size = pool
        self.cache = Path(cache) if cache else None
        key = json.dumps(asdict(self.config), sort_keys=True).encode()
        self.key = hashlib.sha1(key).hexdigest()[:12]
        self._get = lru_cache(maxsize=pool)(self._load)

    def _load(self, j: int):
        from d4rt.data.synthetic import generate

        seed = self.seeds[j]
        path = self.cache / f"synthetic_{self.key}_{seed}.pkl" if self.cache else None
        if path is not None and path.exists():
            with open(path, "rb") as f:
                return pickle.load(f)
        clip = _single_threaded(generate, self.config, seed)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
            with open(tmp, "wb") as f:
                pickle.dump(clip, f)
            os.replace(tmp, path)
        return clip

    def __len__(self) -> int:
        return self.size


class ClipsSource(_IndexedSource):
    """Clips saved as ``.npz`` (d4rt.data.Clip.save) in a folder, with trajectories."""

    def __init__(self, root: str, cache: int = 64):
        from d4rt.data import Clip

        self.paths = sorted(Path(root).glob("*.npz"))
        if not self.paths:
            raise FileNotFoundError(f"no Clip .npz files in {root}")
        self._get = lru_cache(maxsize=cache)(lambda j: Clip.load(self.paths[j]))

    def __len__(self) -> int:
        return len(self.paths)


def build_source(spec: dict):
    spec = dict(spec)
    kind = spec.pop("kind")
    spec.pop("weight", None)
    return SyntheticSource(**spec) if kind == "synthetic" else ClipsSource(**spec)


@dataclass
class Batch:
    """video (B,Tv,h,w,3) float [0,1]; aspect (B,) W/H of each view's crop in source pixels
    (the model's aspect input); queries Queries (B,M); sup Supervision (B,M)."""

    video: torch.Tensor
    aspect: torch.Tensor
    queries: Queries
    sup: Supervision

    def to(self, device) -> Batch:
        return Batch(self.video.to(device), self.aspect.to(device), self.queries.to(device),
                     self.sup.to(device))


def make_example(clip, config, rng: np.random.Generator, gen: torch.Generator, augment: bool):
    """One training example of ``clip``: a view (augmented when ``augment``) and its queries.
    Returns (video (Tv,h,w,3) float [0,1], aspect W/H of the crop, Queries (M,),
    Supervision (M,))."""
    view = sample_view(clip.num_frames, (clip.height, clip.width), config.view_frames,
                       config.view_size, config.augment_config, rng, train=augment)
    video = view.render(clip.video)
    if augment:
        video = photometric(video, config.augment_config, rng)
    sampler = sample_synthetic if hasattr(clip, "targets") else sample_tracks
    queries, sup = sampler(clip, view, config.queries, gen)
    return video, view.aspect_ratio, queries, sup


def collate(items: list) -> Batch:
    """[(video, aspect, Queries, Supervision)] -> one Batch."""
    video = torch.stack([v for v, _, _, _ in items])
    aspect = torch.tensor([a for _, a, _, _ in items], dtype=torch.float64)
    queries = Queries(*(torch.stack([getattr(q, n) for _, _, q, _ in items])
                        for n in ("uv", "t_src", "t_tgt", "t_cam")))
    return Batch(video, aspect, queries, Supervision.stack([s for _, _, _, s in items]))


class TrainStream:
    """:class:`Batch` es of ``batch_size`` examples, a pure function of (seed, step)."""

    def __init__(self, config):
        self.config = config
        self.sources = [build_source(s) for s in config.data]
        w = np.array([float(s.get("weight", 1.0)) for s in config.data])
        if (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"data source weights must be >= 0 with a positive sum, got {w.tolist()}")
        self.weights = w / w.sum()

    def sample(self, step: int, index: int):
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, step, index])
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        source = self.sources[int(rng.choice(len(self.sources), p=self.weights))]
        return make_example(source.clip(rng), cfg, rng, gen, cfg.augment)

    def batch(self, step: int, rank: int = 0, world_size: int = 1):
        """This process's share of global step ``step``."""
        per_rank = self.config.batch_size // world_size
        return collate([self.sample(step, i) for i in range(rank * per_rank, (rank + 1) * per_rank)])


def validation_spec(config) -> dict:
    """The held-out source of ``config.validation``: its ``data`` entry, or else the first
    synthetic training source; a synthetic one reads the ``val`` split unless it names one."""
    val = config.validation
    if "data" in val:
        spec = dict(val["data"])
    else:
        synthetic = [s for s in config.data if s["kind"] == "synthetic"]
        if not synthetic:
            raise ValueError("TrainConfig.validation needs a 'data' source when no training "
                             "source is synthetic")
        spec = {k: v for k, v in synthetic[0].items() if k != "weight"}
    if spec["kind"] == "synthetic":
        spec = {"split": "val", **spec, "pool": val["clips"]}
    return spec


class ValidationSet:
    """``config.validation["clips"]`` held-out examples, fixed for the whole run: the first
    clips of :func:`validation_spec`, unaugmented views, queries from a fixed seed."""

    def __init__(self, config):
        source = build_source(validation_spec(config))
        count = min(config.validation["clips"], len(source))
        self.examples = []
        for j in range(count):
            rng = np.random.default_rng([config.seed, 1, j])
            gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
            self.examples.append(collate([make_example(source.clip_at(j), config, rng, gen, False)]))
