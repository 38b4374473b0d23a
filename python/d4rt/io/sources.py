"""Frames of a video that may still be arriving, read one at a time (never the whole video):
what :func:`d4rt.stream` reads.

Sources: any Python iterable of (H,W,3) frames (or a (T,H,W,3) array); a folder of frames;
a video file; anything ffmpeg opens (``rtsp://``, ``http://``, ``udp://`` … URLs, a camera
device ``/dev/videoN``), through imageio-ffmpeg. ``follow``: a folder or file still being
written — wait for new frames, end after ``timeout`` seconds without one, or (a folder) when
a file named ``END`` appears in it; a growing video file must be in a streaming container
(MPEG-TS, Matroska/WebM, fragmented MP4: an ordinary MP4 is only readable once finished).

Real-time sources (URLs and devices; a file with ``realtime=True`` is read at its own frame
rate, as if live) are read by a thread that never waits for the reconstruction: the frames
wait in a queue of at most ``max_lag``, and when compute falls behind, the oldest waiting
frames are dropped (counted; :meth:`FrameSource.lag_report` says how many) so that the
latency stays bounded instead of the queue growing. Other sources are read when the next
frame is asked for: nothing is dropped.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from d4rt.io.frames import list_images, read_image
from d4rt.io.video import check_frame_selection
from d4rt.pixels import check_values

#: a folder being followed ends when a file of this name appears in it
END_MARKER = "END"
#: seconds between looks at a followed folder or file
POLL_SECONDS = 0.05
#: the first imageio-ffmpeg whose ffmpeg (9) opens a video file still being written (those of
#: 0.5-0.7, ffmpeg 4.2 and 7.0, cannot)
FOLLOWS_FROM = (0, 8)
#: what is not a local path for ffmpeg
URL_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://", "srt://")


class FrameSource:
    """Frames of ``name`` one by one (``iter``; :meth:`numbered` with their numbers in the
    source), every ``stride``-th of them and at most ``max_frames``; ``realtime``: read by a
    thread at the source's pace, the oldest waiting frames past ``max_lag`` dropped (``dropped``)."""

    def __init__(self, frames: Iterator[np.ndarray], name: str, *, realtime: bool = False, max_lag: int | None = None,
                 stride: int = 1, max_frames: int | None = None):
        check_frame_selection(stride, max_frames)
        if max_lag is not None and not (isinstance(max_lag, int) and max_lag >= 1):
            raise ValueError(f"max_lag must be a positive number of frames or None, got {max_lag!r}")
        self.name, self.realtime, self.max_lag = name, realtime, max_lag
        self.stride, self.max_frames = stride, max_frames
        self.dropped = self._reported = 0
        self._frames = frames

    def __iter__(self) -> Iterator[np.ndarray]:
        return (frame for _, frame in self.numbered())

    def numbered(self) -> Iterator[tuple[int, np.ndarray]]:
        """(the frame's number in the source, from 0 as read — before ``stride`` and drops,
        after an ffmpeg ``fps`` resampling —, the frame)."""
        frames = self._kept(self._frames)
        yield from (self._queued(frames) if self.realtime else frames)

    def _kept(self, frames) -> Iterator[tuple[int, np.ndarray]]:
        kept = 0
        for index, frame in enumerate(frames):
            if self.max_frames is not None and kept >= self.max_frames:
                return
            if index % self.stride == 0:
                kept += 1
                yield index, frame

    def _queued(self, frames) -> Iterator[tuple[int, np.ndarray]]:
        """``frames`` read by a thread into a queue of at most ``max_lag`` (oldest dropped)."""
        queue, ready, done, failure = deque(), threading.Condition(), [False], []

        def read():
            try:
                for frame in frames:
                    with ready:
                        queue.append(frame)
                        while self.max_lag is not None and len(queue) > self.max_lag:
                            queue.popleft()
                            self.dropped += 1
                        ready.notify()
            except BaseException as error:  # handed to the reader's thread
                failure.append(error)
            finally:
                with ready:
                    done[0] = True
                    ready.notify()

        threading.Thread(target=read, daemon=True, name=f"d4rt source {self.name}").start()
        while True:
            with ready:
                ready.wait_for(lambda: queue or done[0])
                if not queue:
                    break
                frame = queue.popleft()
            yield frame
        if failure:
            raise failure[0]

    def lag_report(self) -> str | None:
        """One line when frames were dropped since the last report (compute fell behind)."""
        new = self.dropped - self._reported
        if not new:
            return None
        self._reported = self.dropped
        return (f"d4rt stream: compute is behind {self.name}: dropped {new} frames ({self.dropped} so far), the "
                f"oldest of more than {self.max_lag} waiting")


def is_live(source, realtime: bool = False) -> bool:
    """Whether ``source`` cannot be read again from its start: a URL or a camera device, or
    anything read in real time (frames may have been dropped)."""
    text = str(source)
    return bool(realtime) or text.startswith(URL_SCHEMES) or text.startswith("/dev/video")


def open_source(source, *, follow: bool = False, timeout: float = 10.0, realtime: bool | None = None,
                fps: float | None = None, max_lag: int | None = None, stride: int = 1,
                max_frames: int | None = None) -> FrameSource:
    """A :class:`FrameSource` of ``source`` (see the module). ``fps``: ffmpeg sources are
    resampled to this frame rate; ``realtime`` None: True for URLs and devices."""
    if isinstance(source, FrameSource):
        return source
    if not (isinstance(timeout, (int, float)) and timeout > 0):
        raise ValueError(f"timeout must be a number of seconds > 0, got {timeout!r}")
    if fps is not None and not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps must be a frame rate > 0 or None, got {fps!r}")
    options = {"max_lag": max_lag, "stride": stride, "max_frames": max_frames}
    if isinstance(source, (str, Path)):
        text = str(source)
        if text.startswith(URL_SCHEMES) or text.startswith("/dev/video"):
            return FrameSource(_ffmpeg(text, fps=fps, device=text.startswith("/dev/")), text,
                               realtime=realtime is not False, **options)
        path = Path(source)
        if path.is_dir():
            return FrameSource(_folder(path, follow, timeout), text, realtime=bool(realtime), **options)
        if path.is_file() or follow:
            if follow:
                _check_ffmpeg_follows()
            return FrameSource(_ffmpeg(text, fps=fps, follow=follow, timeout=timeout, paced=bool(realtime)), text,
                               realtime=bool(realtime), **options)
        raise ValueError(f"no such video file or folder: {text!r} (a URL starts with one of {', '.join(URL_SCHEMES)})")
    if follow:
        raise ValueError("follow is for a folder or a video file still being written, not a Python iterable")
    if hasattr(source, "detach"):
        source = source.detach().cpu().numpy()
    if isinstance(source, np.ndarray) and source.ndim != 4:
        raise ValueError(f"a video array must have shape (T, H, W, 3), got {source.shape}")
    try:
        frames = iter(source)
    except TypeError:
        raise TypeError(f"source must be a path, URL or an iterable of frames, got {type(source).__name__}") from None
    return FrameSource(_checked(frames), f"<{type(source).__name__}>", realtime=bool(realtime), **options)


def _checked(frames) -> Iterator[np.ndarray]:
    """Each frame as a (H,W,3) uint8 or float32 array in [0, 1]."""
    for index, frame in enumerate(frames):
        if hasattr(frame, "detach"):
            frame = frame.detach().cpu().float().numpy() if frame.is_floating_point() else frame.detach().cpu().numpy()
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"stream frame {index} must be (H, W, 3) RGB, got shape {frame.shape}")
        check_values(frame)
        yield frame if frame.dtype == np.uint8 else frame.astype(np.float32, copy=False)


def _folder(folder: Path, follow: bool, timeout: float) -> Iterator[np.ndarray]:
    """The images of ``folder`` in natural order; with ``follow``, new ones as they appear
    (a file that does not decode yet is retried: it may still be being written) until
    ``timeout`` seconds pass without one or the END marker appears."""
    read, waited_since = 0, time.monotonic()
    while True:
        files = list_images(folder)
        ended = (folder / END_MARKER).exists()
        for path in files[read:]:
            try:
                frame = read_image(path)
            except ValueError:
                if not follow or ended or path != files[-1]:
                    raise
                break  # the newest file, still being written: retried at the next look
            read += 1
            waited_since = time.monotonic()
            yield frame
        if not follow or ended and read == len(list_images(folder)):
            return
        if time.monotonic() - waited_since > timeout:
            return
        time.sleep(POLL_SECONDS)


def _ffmpeg(source: str, *, fps: float | None = None, follow: bool = False, timeout: float = 10.0,
            paced: bool = False, device: bool = False) -> Iterator[np.ndarray]:
    """(H,W,3) uint8 frames ffmpeg decodes from ``source`` (imageio-ffmpeg), one at a time;
    ``follow``: a file still being written (waited for, read until ``timeout`` seconds pass
    without new data); ``paced``: read at the source's frame rate (ffmpeg ``-re``)."""
    import imageio_ffmpeg

    params = ["-f", "v4l2"] if device else []
    if paced:
        params += ["-re"]
    if follow:
        _wait_for_data(Path(source), timeout)
        params += ["-follow", "1", "-rw_timeout", str(int(timeout * 1e6)), "-probesize", "5000",
                   "-analyzeduration", "200000"]
    deadline = time.monotonic() + timeout
    while True:
        reader = imageio_ffmpeg.read_frames(source, input_params=params,
                                            output_params=[] if fps is None else ["-r", f"{fps:g}"])
        try:
            meta = next(reader)
            break
        except (OSError, RuntimeError, StopIteration) as error:
            if follow and time.monotonic() < deadline:  # a file just begun: too little of it to open yet
                time.sleep(10 * POLL_SECONDS)
                continue
            reason = next((line.strip() for line in str(error).splitlines() if line.strip()), type(error).__name__)
            raise ValueError(f"cannot read video {source!r}: ffmpeg could not open it ({reason})") from None
    width, height = meta["size"]
    try:
        for data in reader:
            yield np.frombuffer(data, np.uint8).reshape(height, width, 3)
    finally:
        reader.close()


def _check_ffmpeg_follows() -> None:
    """ValueError when the installed imageio-ffmpeg's ffmpeg cannot open a growing file."""
    import imageio_ffmpeg

    version = imageio_ffmpeg.__version__
    if tuple(int(v) for v in version.split(".")[:2]) < FOLLOWS_FROM:
        wanted = ".".join(map(str, FOLLOWS_FROM))
        raise ValueError(f"following a video file still being written needs imageio-ffmpeg >= {wanted} (its ffmpeg "
                         f"opens a growing file), this one is {version}: pip install -U imageio-ffmpeg (or follow "
                         f"a folder of frames)")


def _wait_for_data(path: Path, timeout: float) -> None:
    """Wait until ``path`` exists and holds data; ValueError after ``timeout`` seconds."""
    start = time.monotonic()
    while not (path.is_file() and path.stat().st_size > 0):
        if time.monotonic() - start > timeout:
            raise ValueError(f"no video appeared at {str(path)!r} within {timeout:g} s")
        time.sleep(POLL_SECONDS)
