"""Writing frames as an mp4 video, atomically (the optional extra `norml[video]`: imageio, imageio-ffmpeg).

    with VideoWriter("out.mp4", fps=20) as video:   # checks the path and the extra first
        for frame in frames:                        # each (H, W, 3) uint8, all the same size
            video.append(frame)

Frames stream into a temporary file beside the target, which is renamed over it only when the
`with` block ends without an error: a reader never sees a partial video, and a failed write
leaves no file behind (and an existing target as it was).
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from norml.errors import NormlError
from norml.fsutil import fsync_file

EXTRA_HINT = "pip install 'norml[video]' (imageio and imageio-ffmpeg)"


class VideoError(NormlError, ValueError):
    """A video path that cannot be written, or the video extra missing."""


def video_path_problem(path: str | Path) -> str | None:
    """Why `path` cannot take an mp4 video (wrong suffix, a directory, no writable parent), or None."""
    path = Path(path)
    if path.suffix.lower() != ".mp4":
        return f"--video {str(path)!r}: the video is written as mp4, so the file name must end in .mp4"
    if path.is_dir():
        return f"--video {str(path)!r} is a directory"
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        return f"--video {str(path)!r}: the directory {str(parent)!r} does not exist"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"--video {str(path)!r}: the directory {str(parent)!r} is not writable"
    return None


def require_video_extra() -> Any:
    """imageio.v2, once imageio-ffmpeg is known to be there; VideoError naming the extra otherwise."""
    try:  # by name: the extra may be absent where the types are checked
        imageio = importlib.import_module("imageio.v2")
        importlib.import_module("imageio_ffmpeg")  # the mp4 encoder imageio uses
    except ImportError as exc:
        raise VideoError(f"writing a video needs the 'video' extra: {EXTRA_HINT} ({exc})") from None
    return imageio


class VideoWriter:
    """An mp4 at `path`, `fps` frames per second, published when the `with` block succeeds.

    Raises VideoError (before anything is written) for a bad path or a missing extra, and
    ValueError for a frame of another shape than the first or not (H, W, 3) uint8.
    """

    def __init__(self, path: str | Path, fps: float):
        problem = video_path_problem(path)
        if problem is not None:
            raise VideoError(problem)
        self._imageio = require_video_extra()
        self.path = Path(path)
        self.fps = float(fps)
        self.frames = 0
        self._shape: tuple[int, ...] | None = None
        # the temporary keeps the .mp4 suffix: ffmpeg picks the container from it
        self._tmp = self.path.with_name(f".{self.path.stem}.{os.getpid()}.tmp.mp4")
        self._writer: Any = None

    def __enter__(self) -> VideoWriter:
        # macro_block_size 2: even frame sizes stay as they are (yuv420p needs even sides; odd ones are padded)
        self._writer = self._imageio.get_writer(
            self._tmp, fps=self.fps, codec="libx264", macro_block_size=2, quality=7, ffmpeg_log_level="error"
        )
        return self

    def append(self, frame: np.ndarray) -> None:
        """Add one (H, W, 3) uint8 frame."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"a video frame is (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self._shape is None:
            self._shape = frame.shape
        elif frame.shape != self._shape:
            raise ValueError(f"every frame must be {self._shape}, got {frame.shape}")
        self._writer.append_data(frame)
        self.frames += 1

    def __exit__(self, exc_type, exc, traceback) -> None:
        try:
            self._writer.close()
            if exc_type is None:
                if self.frames == 0:
                    raise ValueError("no frames to write")
                fsync_file(self._tmp)  # complete contents before the rename publishes them
                os.replace(self._tmp, self.path)
        finally:
            self._tmp.unlink(missing_ok=True)
