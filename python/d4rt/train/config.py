"""Training configuration: one JSON file (examples in configs/)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from d4rt.train.augment import AugmentConfig
from d4rt.train.sampling import QueryConfig

_SOURCE_KEYS = {"synthetic": {"kind", "weight", "config", "pool", "cache", "split"},
                "clips": {"kind", "weight", "root", "cache", "static"}}


def _check_source(source: dict, entry: str) -> None:
    if not isinstance(source, dict) or source.get("kind") not in _SOURCE_KEYS:
        raise ValueError(f"{entry}: kind must be 'synthetic' or 'clips', got {source!r}")
    unknown = set(source) - _SOURCE_KEYS[source["kind"]]
    if unknown:
        raise ValueError(f"{entry}: unknown keys {sorted(unknown)} for a {source['kind']!r} source")
    if source["kind"] == "clips" and "root" not in source:
        raise ValueError(f"{entry}: a 'clips' source needs a 'root' folder")


def _check_init(init: dict) -> None:
    if not isinstance(init, dict) or init.get("encoder") != "videomae" or "path" not in init:
        raise ValueError(f"TrainConfig.init must be {{'encoder': 'videomae', 'path': checkpoint, "
                         f"...}}, got {init!r}")
    unknown = set(init) - {"encoder", "path", "trust_pickle"}
    if unknown:
        raise ValueError(f"TrainConfig.init: unknown options {sorted(unknown)}")


@dataclass
class TrainConfig:
    """Everything a run needs. Sizes: ``batch_size`` clips per step over all processes,
    each a view of ``view_frames`` frames at ``view_size`` (h, w) with ``queries.num_queries``
    queries.

    model: {"preset": name, ...D4RTConfig overrides} or {"from_pretrained": dir}.
    data: mixture of sources, each {"kind": "synthetic", "weight": w, "config": {...
      SyntheticConfig fields}, "pool": clips kept in memory} or {"kind": "clips",
      "weight": w, "root": folder of Clip .npz files}.
    workers: processes that make batches ahead of the training step (0: in the training
      process, when needed); the batches are the same for any value.
    init: None, or {"encoder": "videomae", "path": checkpoint} to start the encoder from a
      VideoMAE / VideoMAE-v2 checkpoint (d4rt.model.videomae) when the run starts fresh.
    validation: None (off) or {"every": N steps, "clips": n (default 8), "data": a source
      (default: the first synthetic one, its ``val`` split)}: held-out loss terms logged as
      ``val_loss_*`` every N steps and at the end.
    """

    model: dict = field(default_factory=lambda: {"preset": "tiny"})
    data: list = field(default_factory=lambda: [{"kind": "synthetic", "weight": 1.0}])
    out: str = "runs/default"
    steps: int = 10_000
    batch_size: int = 4
    view_frames: int = 16
    view_size: tuple[int, int] = (128, 128)
    lr: float = 1e-4
    min_lr: float = 1e-6
    warmup_steps: int = 2_500
    weight_decay: float = 0.03
    grad_clip: float = 10.0
    bf16: bool = True
    activation_checkpointing: bool = False
    fsdp: bool = False
    augment: bool = True
    augment_config: AugmentConfig = field(default_factory=AugmentConfig)
    queries: QueryConfig = field(default_factory=QueryConfig)
    checkpoint_every: int = 100
    snapshot_steps: tuple[int, ...] = ()  # also export the model at these steps (out/model_step<N>)
    log_every: int = 10
    seed: int = 0
    overfit_batch: bool = False  # reuse step 0's batch every step (a sanity check)
    threads: int | None = None
    validation: dict | None = None
    workers: int = 0
    init: dict | None = None

    def __post_init__(self):
        if isinstance(self.augment_config, dict):
            self.augment_config = AugmentConfig(**{k: tuple(v) if isinstance(v, list) else v
                                                   for k, v in self.augment_config.items()})
        if isinstance(self.queries, dict):
            self.queries = QueryConfig(**self.queries)
        self.view_size = tuple(self.view_size)
        self.snapshot_steps = tuple(self.snapshot_steps)
        for name in ("steps", "batch_size", "view_frames", "checkpoint_every", "log_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name} must be a positive int, got {value!r}")
        if not 0 < self.min_lr <= self.lr:
            raise ValueError(f"TrainConfig needs 0 < min_lr <= lr, got min_lr={self.min_lr!r}, lr={self.lr!r}")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise ValueError(f"TrainConfig.warmup_steps must be an int >= 0, got {self.warmup_steps!r}")
        if self.weight_decay < 0 or self.grad_clip <= 0:
            raise ValueError(f"TrainConfig needs weight_decay >= 0 and grad_clip > 0, got "
                             f"{self.weight_decay!r}, {self.grad_clip!r}")
        if len(self.view_size) != 2 or min(self.view_size) < 1:
            raise ValueError(f"TrainConfig.view_size must be (height, width), got {self.view_size!r}")
        if not self.data:
            raise ValueError("TrainConfig.data must list at least one source")
        for i, source in enumerate(self.data):
            _check_source(source, f"TrainConfig.data[{i}]")
        if not isinstance(self.workers, int) or isinstance(self.workers, bool) or self.workers < 0:
            raise ValueError(f"TrainConfig.workers must be an int >= 0, got {self.workers!r}")
        if self.init is not None:
            _check_init(self.init)
        if self.validation is not None:
            self.validation = {"clips": 8, **self.validation}
            unknown = set(self.validation) - {"every", "clips", "data"}
            if unknown:
                raise ValueError(f"TrainConfig.validation: unknown options {sorted(unknown)}")
            for name in ("every", "clips"):
                value = self.validation.get(name)
                if not isinstance(value, int) or value < 1:
                    raise ValueError(f"TrainConfig.validation['{name}'] must be a positive int, "
                                     f"got {value!r}")
            if "data" in self.validation:
                _check_source(self.validation["data"], "TrainConfig.validation['data']")

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"training config {path} does not exist")
        raw = json.loads(path.read_text())
        unknown = set(raw) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"{path}: unknown training options {sorted(unknown)}")
        return cls(**raw)

    def to_dict(self) -> dict:
        return asdict(self)
