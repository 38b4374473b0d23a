"""Many videos, one output folder each (``d4rt reconstruct VIDEO... -o DIR``).

Inputs are video files, folders (the videos in them; a folder of frames is one video) and
text files listing them. A video whose folder is complete (its ``reconstruction.npz``,
written last, exists) is skipped, so a killed run resumes; a video that fails is recorded
and the others go on. Under torchrun (``torchrun --nproc_per_node=N -m d4rt reconstruct
...``) the list is sharded over the ranks, one device per rank (CUDA: the local rank's
GPU, else the CPU), and rank 0 writes ``summary.txt`` / ``summary.json`` for all of them.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from datetime import timedelta
from pathlib import Path

import torch
from tqdm import tqdm

from d4rt.data.readers import IMAGE_SUFFIXES

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".gif")
LIST_SUFFIXES = (".txt", ".lst")
COMPLETE = "reconstruction.npz"  # written last by d4rt.io.outputs.write_outputs


@dataclass
class Outcome:
    """What happened to one video: status "done", "skipped" (already complete) or "failed"."""

    video: str
    folder: str
    status: str
    seconds: float = 0.0
    queries: int = 0
    error: str = ""


def expand(inputs: Sequence[str | Path]) -> list[Path]:
    """The videos named by ``inputs`` (files, folders, .txt/.lst lists; relative lines are
    relative to the list's folder; blank lines and # comments skipped), duplicates dropped."""
    videos: list[Path] = []
    for item in inputs:
        path = Path(item).expanduser()
        if path.is_file() and path.suffix.lower() in LIST_SUFFIXES:
            lines = [line.strip() for line in path.read_text().splitlines()]
            videos += [path.parent / line for line in lines if line and not line.startswith("#")]
        elif path.is_dir() and not _is_frame_folder(path):
            found = sorted(p for p in path.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file())
            if not found:
                raise ValueError(f"video folder {path} holds no videos ({', '.join(VIDEO_SUFFIXES)}) or frames")
            videos += found
        elif path.exists():
            videos.append(path)
        else:
            raise ValueError(f"video {path} does not exist")
    return list(dict.fromkeys(videos))


def is_many(inputs: Sequence[str | Path]) -> bool:
    """Whether ``inputs`` need one folder per video: several, a list or a folder of videos,
    or a torchrun launch."""
    if len(inputs) != 1 or world()[1] > 1:
        return True
    path = Path(inputs[0])
    return (path.is_file() and path.suffix.lower() in LIST_SUFFIXES) or (path.is_dir() and not _is_frame_folder(path))


def _is_frame_folder(path: Path) -> bool:
    return any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir())


def folder_names(videos: Sequence[Path]) -> list[str]:
    """One output folder name per video: its stem, "-2", "-3"... for repeated stems."""
    names, seen = [], {}
    for video in videos:
        stem = video.stem if video.suffix.lower() in VIDEO_SUFFIXES else video.name
        seen[stem] = seen.get(stem, 0) + 1
        names.append(stem if seen[stem] == 1 else f"{stem}-{seen[stem]}")
    return names


def world() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment; (0, 1, 0) otherwise."""
    return tuple(int(os.environ.get(k, d)) for k, d in (("RANK", 0), ("WORLD_SIZE", 1), ("LOCAL_RANK", 0)))


def rank_device(local_rank: int) -> torch.device:
    """The local rank's GPU when CUDA is available, else the CPU."""
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    return torch.device("cpu")


class _QueryCounter:
    """Counts the queries the model decodes (a hook on its heads)."""

    def __init__(self, model):
        self.count = 0
        self._handle = model.heads.register_forward_hook(self._add) if hasattr(model, "heads") else None

    def _add(self, module, inputs, output):
        self.count += inputs[0].shape[:-1].numel()

    def close(self):
        if self._handle is not None:
            self._handle.remove()


def run(
    inputs: Sequence[str | Path],
    out_dir: str | Path,
    load_model: Callable[[torch.device], object],
    process: Callable[[Path, Path, object], object],
    *,
    progress: bool = True,
) -> list[Outcome]:
    """Reconstruct every video of ``inputs`` into ``out_dir``/<name>/ with
    ``process(video, folder, model)``; ``load_model(device)`` is called once per rank.
    Returns every video's Outcome (on rank 0; a rank's own on the others) after writing
    the summary."""
    videos = expand(inputs)
    if not videos:
        raise ValueError("no videos given")
    out_dir = Path(out_dir)
    jobs = list(zip(videos, (out_dir / name for name in folder_names(videos))))
    rank, size, local_rank = world()
    group = size > 1 and _init_group()
    device = rank_device(local_rank)
    if group and rank != 0:
        torch.distributed.barrier()  # rank 0 downloads / converts the weights first
    model = load_model(device)
    if group and rank == 0:
        torch.distributed.barrier()
    mine = jobs[rank::size]
    outcomes = _run_shard(mine, model, process, progress, rank, size)
    if group:
        gathered = [None] * size
        torch.distributed.gather_object(outcomes, gathered if rank == 0 else None, dst=0)
        torch.distributed.barrier()  # a rank destroying the group mid-gather can hang (torch 2.6 gloo)
        torch.distributed.destroy_process_group()
        if rank != 0:
            return outcomes
        order = {str(video): i for i, (video, _) in enumerate(jobs)}
        outcomes = sorted((o for part in gathered for o in part), key=lambda o: order[o.video])
    write_summary(out_dir, outcomes)
    return outcomes


def _init_group() -> bool:
    # gloo carries only the summary objects; models never communicate. Ranks may finish
    # hours apart, hence the long timeout.
    torch.distributed.init_process_group("gloo", timeout=timedelta(days=7))
    return True


def _run_shard(jobs, model, process, progress: bool, rank: int, size: int) -> list[Outcome]:
    """This rank's videos in order, with a bar of videos done / total and queries/s."""
    bar = tqdm(total=len(jobs), desc="videos" if size == 1 else f"rank {rank} videos", unit="video",
               disable=not progress, position=rank)
    outcomes, queries, busy = [], 0, 0.0
    for video, folder in jobs:
        outcomes.append(_one(video, folder, model, process))
        queries, busy = queries + outcomes[-1].queries, busy + outcomes[-1].seconds
        bar.update(1)
        if busy:
            bar.set_postfix_str(f"{queries / busy:,.0f} queries/s")
    bar.close()
    return outcomes


def _one(video: Path, folder: Path, model, process) -> Outcome:
    if (folder / COMPLETE).is_file():
        return Outcome(str(video), str(folder), "skipped")
    counter = _QueryCounter(model) if model is not None else None
    start = time.perf_counter()
    try:
        process(video, folder, model)
    except Exception as error:  # noqa: BLE001 - one broken video must not stop the others
        message = str(error).strip().splitlines()[0] if str(error).strip() else ""
        return Outcome(str(video), str(folder), "failed", time.perf_counter() - start,
                       error=f"{type(error).__name__}: {message}")
    finally:
        if counter is not None:
            counter.close()
    return Outcome(str(video), str(folder), "done", time.perf_counter() - start,
                   counter.count if counter is not None else 0)


def write_summary(out_dir: Path, outcomes: Sequence[Outcome]) -> Path:
    """``summary.txt`` (one line per video, failures with their error) + ``summary.json``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    counts = {s: sum(o.status == s for o in outcomes) for s in ("done", "skipped", "failed")}
    lines = [f"{len(outcomes)} videos: {counts['done']} done, {counts['skipped']} skipped "
             f"(already complete), {counts['failed']} failed"]
    for o in outcomes:
        detail = {"done": f"{o.seconds:.1f} s, {o.queries:,} queries", "skipped": "already complete",
                  "failed": o.error}[o.status]
        lines.append(f"{o.status.upper():8s} {o.video} -> {o.folder}: {detail}")
    (out_dir / "summary.json").write_text(json.dumps([asdict(o) for o in outcomes], indent=1))
    path = out_dir / "summary.txt"
    path.write_text("\n".join(lines) + "\n")
    return path
