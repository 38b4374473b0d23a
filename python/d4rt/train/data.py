"""The training stream: a weighted mixture of sources, deterministic in (seed, step, index).

Sample ``index`` of global step ``step`` depends on nothing else, so a resumed run and a
run split over any number of processes see exactly the same data ("data position" is
the step).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from d4rt.atomic import atomic_path
from d4rt.train.augment import photometric, sample_view
from d4rt.train.depth_queries import sample_depth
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

    cache: optional folder where generated clips are kept (``Clip.save`` .npz files, arrays
    and a JSON header, named by a hash of the generator config and the seed), so a resumed
    or repeated run does not render them again (≈ 0.6–2 s per clip). A cached clip is read
    without pickle and its scene, which answers ``targets``, is drawn again from the seed
    (no rendering); a file there that is not such a clip is regenerated and replaced.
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
        from d4rt.data import Clip
        from d4rt.data.scene_gen import sample_scene
        from d4rt.data.synthetic import SyntheticClip, generate

        seed = self.seeds[j]
        path = self.cache / f"synthetic_{self.key}_{seed}.npz" if self.cache else None
        if path is not None and path.exists():
            try:
                saved = Clip.load(path)
            except (ValueError, OSError, zipfile.BadZipFile):
                pass  # not a clip this cache wrote: generated again below
            else:
                return SyntheticClip(**saved.clip_fields(), scene=sample_scene(self.config, seed))
        clip = _single_threaded(generate, self.config, seed)
        if path is not None:
            with atomic_path(path) as tmp:
                clip.save(tmp)
        return clip

    def __len__(self) -> int:
        return self.size


TRACK_FIELDS = ("tracks_3d", "tracks_2d", "visibility", "world_to_cam")
DEPTH_FIELDS = ("depth", "intrinsics", "world_to_cam")
TRACK_SHARE = 0.5  # of the queries of a clip with both tracks and depth, the share on tracks


def label_kinds(present) -> list[str]:
    """Which labels a clip with these array fields can give: "tracks" and/or "depth"."""
    present = set(present)
    return [kind for kind, need in (("tracks", TRACK_FIELDS), ("depth", DEPTH_FIELDS))
            if present.issuperset(need)]


def check_clip_file(path: Path, entry: str) -> None:
    """Raise a ValueError naming ``entry`` and the file when a saved clip cannot be trained
    on: no tracks (tracks_3d, tracks_2d, visibility, world_to_cam) and no depth (depth,
    intrinsics, world_to_cam), or depth/masks/normals whose size differs from the video."""
    from d4rt.data.clip import stored_shapes

    shapes = stored_shapes(path)
    if not label_kinds(shapes):
        raise ValueError(
            f"{entry}: {path.name} has neither tracks ({', '.join(TRACK_FIELDS)}) nor depth "
            f"({', '.join(DEPTH_FIELDS)}); it holds only {sorted(shapes)}")
    frames = shapes.get("video", [0, 0, 0])[:3]
    for name in ("depth", "masks", "normals"):
        if name in shapes and shapes[name][:3] != frames:
            raise ValueError(f"{entry}: {path.name}: {name} is {shapes[name][:3]} (T, H, W) but the "
                             f"video is {frames}")


class ClipsSource(_IndexedSource):
    """Saved clips in a folder: ``.npz`` files (d4rt.data.Clip.save, decompressed into
    memory on load, ``cache`` of them kept) and/or clip folders (Clip.save_dir, as written
    by ``d4rt data prepare``: memory-mapped, so only the frames a view uses are read).

    Every clip is checked on construction (headers only): it must carry tracks or depth
    with intrinsics and poses, at the video's size. ``static`` overrides the clips'
    ``meta["static"]`` (True: nothing moves, so depth labels any t_tgt).
    """

    def __init__(self, root: str, cache: int = 64, static: bool | None = None, entry: str = "clips"):
        from d4rt.data.clip import CLIP_HEADER

        folder = Path(root)
        if not folder.is_dir():
            raise ValueError(f"{entry}: root {str(root)!r} is not a folder")
        self.paths = sorted(p for p in folder.iterdir() if not p.name.startswith(".")  # not temporaries
                            and (p.suffix == ".npz" or (p / CLIP_HEADER).is_file()))
        if not self.paths:
            raise ValueError(f"{entry}: no Clip .npz files or clip folders in {str(root)!r}")
        for path in self.paths:
            check_clip_file(path, entry)
        self.static = static
        self._get = lru_cache(maxsize=cache)(self._load)

    def _load(self, j: int):
        from d4rt.data import Clip

        path = self.paths[j]
        clip = Clip.load_dir(path) if path.is_dir() else Clip.load(path)
        if self.static is not None:
            clip.meta["static"] = bool(self.static)
        return clip

    def __len__(self) -> int:
        return len(self.paths)


def build_source(spec: dict, entry: str = "data source"):
    spec = dict(spec)
    kind = spec.pop("kind")
    spec.pop("weight", None)
    return SyntheticSource(**spec) if kind == "synthetic" else ClipsSource(**spec, entry=entry)


def label_queries(clip, view, queries, gen: torch.Generator):
    """Queries and labels of a view: exact synthetic targets, else the clip's tracks and/or
    its depth maps (a ``TRACK_SHARE`` of the queries on tracks when it has both)."""
    if hasattr(clip, "targets"):
        return sample_synthetic(clip, view, queries, gen)
    present = [n for n in TRACK_FIELDS + DEPTH_FIELDS if getattr(clip, n) is not None]
    kinds = label_kinds(present)
    if kinds == ["tracks"]:
        return sample_tracks(clip, view, queries, gen)
    if kinds == ["depth"]:
        return sample_depth(clip, view, queries, gen)
    if not kinds:
        raise ValueError(f"clip {clip.name!r} has neither tracks nor depth with intrinsics and poses")
    n_tracks = int(round(TRACK_SHARE * queries.num_queries))
    q1, s1 = sample_tracks(clip, view, queries, gen, num_queries=n_tracks)
    q2, s2 = sample_depth(clip, view, queries, gen, num_queries=queries.num_queries - n_tracks)
    return Queries.cat([q1, q2]), Supervision.cat([s1, s2])


@dataclass
class Batch:
    """video (B,Tv,h,w,3) float [0,1]; aspect (B,) W/H of each view's crop in source pixels
    (the model's aspect input); queries Queries (B,M); sup Supervision (B,M)."""

    video: torch.Tensor
    aspect: torch.Tensor
    queries: Queries
    sup: Supervision

    def to(self, device, non_blocking: bool = False) -> Batch:
        return Batch(*(x.to(device, non_blocking=non_blocking)
                       for x in (self.video, self.aspect, self.queries, self.sup)))

    def pin_memory(self) -> Batch:
        """A copy in page-locked memory (DataLoader(pin_memory=True) calls this), so that
        ``to(cuda, non_blocking=True)`` overlaps the copy with compute."""
        return Batch(*(x.pin_memory() for x in (self.video, self.aspect, self.queries, self.sup)))


def make_example(clip, config, rng: np.random.Generator, gen: torch.Generator, augment: bool):
    """One training example of ``clip``: a view (augmented when ``augment``) and its queries.
    Returns (video (Tv,h,w,3) float [0,1], aspect W/H of the crop, Queries (M,),
    Supervision (M,))."""
    view = sample_view(clip.num_frames, (clip.height, clip.width), config.view_frames,
                       config.view_size, config.augment_config, rng, train=augment)
    video = view.render(clip.video)
    if augment:
        video = photometric(video, config.augment_config, rng)
    queries, sup = label_queries(clip, view, config.queries, gen)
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
        self.sources = [build_source(s, f"TrainConfig.data[{i}]") for i, s in enumerate(config.data)]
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

    def batches(self, steps, rank: int = 0, world_size: int = 1, pin_memory: bool = False):
        """An iterator over this process's batches of the global steps ``steps`` (in order).

        With ``config.workers`` = 0 each batch is made when asked; with N > 0, N worker
        processes make whole batches ahead of time (two each in flight). A batch is a pure
        function of (seed, step), so both give exactly the same batches.
        """
        workers = self.config.workers
        if workers == 0:
            return (self.batch(step, rank, world_size) for step in steps)
        return iter(torch.utils.data.DataLoader(
            _StepBatches(self, rank, world_size), sampler=list(steps), batch_size=None,
            num_workers=workers, pin_memory=pin_memory, prefetch_factor=2,
            generator=torch.Generator().manual_seed(0)))  # keeps the global torch RNG untouched


class _StepBatches(torch.utils.data.Dataset):
    """Item ``step`` = this process's batch of global step ``step``."""

    def __init__(self, stream: TrainStream, rank: int, world_size: int):
        self.stream, self.rank, self.world_size = stream, rank, world_size

    def __getitem__(self, step: int) -> Batch:
        return self.stream.batch(int(step), self.rank, self.world_size)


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
        source = build_source(validation_spec(config), "TrainConfig.validation['data']")
        count = min(config.validation["clips"], len(source))
        self.examples = []
        for j in range(count):
            rng = np.random.default_rng([config.seed, 1, j])
            gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
            self.examples.append(collate([make_example(source.clip_at(j), config, rng, gen, False)]))
