"""Writing frames as an mp4 video, atomically (the optional extra `norml[video]`: imageio-ffmpeg's ffmpeg).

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
import subprocess
from fractions import Fraction
from pathlib import Path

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


def require_video_extra() -> str:
    """The path of imageio-ffmpeg's ffmpeg executable; VideoError naming the extra otherwise."""
    try:  # by name: the extra may be absent where the types are checked
        imageio_ffmpeg = importlib.import_module("imageio_ffmpeg")
        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError) as exc:  # RuntimeError: no ffmpeg binary found
        raise VideoError(f"writing a video needs the 'video' extra: {EXTRA_HINT} ({exc})") from None


# H.264 at imageio's quality 7 of 10 (crf 15); yuv420p, which every player reads, needs even sides
_QUALITY_CRF = "15"
_EVEN_SIDES = "pad=ceil(iw/2)*2:ceil(ih/2)*2"


class VideoWriter:
    """An mp4 at `path`, `fps` frames per second, published when the `with` block succeeds.

    Raises VideoError (before anything is written) for a bad path or a missing extra, and
    ValueError for a frame of another shape than the first or not (H, W, 3) uint8. Odd frame
    sides are padded by one black row or column.

    Frames go through a pipe to ffmpeg, started without a fork in this process: imageio's writer
    forks (its `preexec_fn`), which under JAX's threads warns of a deadlock (`os.fork() was
    called`). `process_group=0` keeps ffmpeg out of the terminal's Ctrl-C, as imageio does.
    """

    def __init__(self, path: str | Path, fps: float):
        problem = video_path_problem(path)
        if problem is not None:
            raise VideoError(problem)
        self._ffmpeg = require_video_extra()
        self.path = Path(path)
        self.fps = float(fps)
        self.frames = 0
        self._shape: tuple[int, ...] | None = None
        # the temporary keeps the .mp4 suffix: ffmpeg picks the container from it
        self._tmp = self.path.with_name(f".{self.path.stem}.{os.getpid()}.tmp.mp4")
        self._process: subprocess.Popen | None = None

    def __enter__(self) -> VideoWriter:
        return self

    def _start(self, height: int, width: int) -> subprocess.Popen:
        # ffmpeg's input: raw RGB frames on stdin (as imageio-ffmpeg's writer passes them)
        command = [self._ffmpeg, "-y", "-f", "rawvideo", "-vcodec", "rawvideo", "-s", f"{width}x{height}"]
        command += ["-pix_fmt", "rgb24", "-r", str(Fraction(self.fps).limit_denominator()), "-i", "-", "-an"]
        command += ["-vcodec", "libx264", "-pix_fmt", "yuv420p", "-crf", _QUALITY_CRF]
        if height % 2 or width % 2:
            command += ["-vf", _EVEN_SIDES]
        command += ["-v", "error", str(self._tmp)]
        # no preexec_fn (it would fork with Python's fork hooks, JAX's warning among them)
        return subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, process_group=0
        )

    def append(self, frame: np.ndarray) -> None:
        """Add one (H, W, 3) uint8 frame."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"a video frame is (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self._shape is None:
            self._shape = frame.shape
            self._process = self._start(frame.shape[0], frame.shape[1])
        elif frame.shape != self._shape:
            raise ValueError(f"every frame must be {self._shape}, got {frame.shape}")
        assert self._process is not None and self._process.stdin is not None
        try:
            self._process.stdin.write(np.ascontiguousarray(frame).tobytes())
        except BrokenPipeError:  # ffmpeg stopped: its own message says why
            raise VideoError(f"ffmpeg stopped writing {str(self.path)!r}: {self._stop()}") from None
        self.frames += 1

    def _stop(self) -> str:
        """Close ffmpeg's input, wait for it; returns what it printed on stderr."""
        assert self._process is not None
        _, err = self._process.communicate()
        return err.decode(errors="replace").strip()

    def __exit__(self, exc_type, exc, traceback) -> None:
        try:
            if exc_type is not None and self._process is not None:
                self._process.kill()  # the video is abandoned: no need to finish encoding it
                self._process.communicate()
            elif exc_type is None:
                if self._process is None:
                    raise ValueError("no frames to write")
                message = self._stop()
                if self._process.returncode != 0:
                    raise VideoError(
                        f"ffmpeg failed writing {str(self.path)!r} (exit {self._process.returncode}): {message}"
                    )
                fsync_file(self._tmp)  # complete contents before the rename publishes them
                os.replace(self._tmp, self.path)
        finally:
            self._tmp.unlink(missing_ok=True)
