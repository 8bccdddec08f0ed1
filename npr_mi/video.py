"""Videos of rendered views: MP4 (H.264 through imageio-ffmpeg) and animated GIF (Pillow).

:func:`write_video` takes the frames of an orbit — arrays or the PNG files
``npr-mi render`` wrote — and writes one file, atomically (a temporary file
next to the target, renamed onto it once complete).

Frames
------
``uint8`` arrays and image files are display values and are written as they
are; floating-point arrays are linear RGB in [0, 1] and are sRGB-encoded
first, like every 8-bit image npr-mi writes.  Grey frames are expanded to RGB
and an alpha channel is dropped.  All frames must have the same size.
H.264 with 4:2:0 chroma needs an even width and height: an odd size is padded
by repeating the last row / column.  In a GIF, identical consecutive frames
are stored once with their durations summed (Pillow's writer), so playback
time is unchanged but fewer frames decode back.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .utils import atomic_path

#: File name extensions :func:`write_video` writes.
VIDEO_FORMATS = (".mp4", ".gif")
#: Frames per second of ``npr-mi render --video``.
DEFAULT_FPS = 12.0
#: The frame rates :func:`write_video` accepts (a GIF stores a frame's duration in 1/100 s, 16 bits).
MIN_FPS, MAX_FPS = 0.1, 240.0


def check_video_path(path) -> Path:
    """``path`` as a Path when its extension is one of :data:`VIDEO_FORMATS`, else ``ValueError``."""
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise ValueError(f"video: expected a file name ending in {' or '.join(VIDEO_FORMATS)}, got {path!r}")
    p = Path(path)
    if p.suffix.lower() not in VIDEO_FORMATS:
        raise ValueError(f"video: {p}: unsupported extension {p.suffix or '(none)'!r} "
                         f"(expected {' or '.join(VIDEO_FORMATS)})")
    if p.is_dir():
        raise ValueError(f"video: {p}: is a directory")
    return p


def _frame_uint8(frame, i: int) -> np.ndarray:
    """One frame as (H, W, 3) uint8."""
    if isinstance(frame, (str, os.PathLike)):
        import imageio.v3 as iio

        try:
            x = np.asarray(iio.imread(frame))
        except Exception as e:  # imageio raises many types for unreadable files
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ValueError(f"frames[{i}]: {frame}: not a readable image ({msg})") from None
        if x.dtype == np.uint16:
            x = (x.astype(np.float64) / 257.0).round().astype(np.uint8)
        elif x.dtype != np.uint8:
            raise ValueError(f"frames[{i}]: {frame}: expected an 8- or 16-bit image, got {x.dtype}")
    else:
        x = np.asarray(frame)
        if x.dtype == np.uint8:
            pass
        elif np.issubdtype(x.dtype, np.floating):
            from .images import to_uint8

            x = to_uint8(x)
        else:
            raise ValueError(f"frames[{i}]: expected uint8 or float values, got {x.dtype}")
    if x.ndim == 2:
        x = x[..., None]
    if x.ndim != 3 or x.shape[2] not in (1, 2, 3, 4) or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"frames[{i}]: expected an (H, W[, C]) image, got shape {x.shape}")
    if x.shape[2] in (1, 2):
        x = np.repeat(x[..., :1], 3, axis=2)
    return np.ascontiguousarray(x[..., :3])


def _even(x: np.ndarray) -> np.ndarray:
    h, w = x.shape[:2]
    if h % 2 or w % 2:
        x = np.pad(x, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return x


def write_video(path, frames, fps: float = DEFAULT_FPS, loop: bool = True) -> Path:
    """Write ``frames`` as a video file (``.mp4`` or ``.gif``), atomically.

    Parameters
    ----------
    path : str or Path
        Output file; the extension picks the format (:data:`VIDEO_FORMATS`).
    frames : sequence
        (H, W[, C]) arrays — uint8 as they are, float as linear RGB in [0, 1]
        (sRGB-encoded) — or image files (PNG...).  At least one; all of one size.
    fps : float
        Frames per second, in [:data:`MIN_FPS`, :data:`MAX_FPS`].
    loop : bool
        GIF only: loop forever (else play once).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        An unsupported extension, no frames, frames of different sizes or an
        unreadable frame file, an ``fps`` outside [:data:`MIN_FPS`,
        :data:`MAX_FPS`]; the message names the argument.  Nothing is left at ``path`` on error.
    """
    p = check_video_path(path)
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"fps: expected a number, got {fps!r}") from None
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise ValueError(f"fps: expected a number in [{MIN_FPS:g}, {MAX_FPS:g}] frames per second, got {fps:g}")
    frames = list(frames)
    if not frames:
        raise ValueError("frames: no frames to write")
    imgs = []
    for i, f in enumerate(frames):
        x = _frame_uint8(f, i)
        if imgs and x.shape != imgs[0].shape:
            raise ValueError(f"frames[{i}]: size {x.shape[1]}x{x.shape[0]} differs from frames[0] "
                             f"({imgs[0].shape[1]}x{imgs[0].shape[0]})")
        imgs.append(x)
    ext = p.suffix.lower()
    with atomic_path(p, suffix=ext) as tmp:
        if ext == ".gif":
            import imageio.v3 as iio

            # Pillow's GIF writer: duration per frame in milliseconds, loop=0 loops forever
            kw = {"loop": 0} if loop else {}
            iio.imwrite(tmp, np.stack(imgs), extension=".gif", duration=1000.0 / fps, **kw)
        else:
            import imageio.v2 as iio2

            writer = iio2.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                     pixelformat="yuv420p", macro_block_size=1, quality=8,
                                     ffmpeg_log_level="error")
            try:
                for x in imgs:
                    writer.append_data(_even(x))
            finally:
                writer.close()
    return p


def read_video(path) -> np.ndarray:
    """Decode a video file into (N, H, W, 3) uint8 frames (to check what :func:`write_video` wrote)."""
    import imageio.v3 as iio

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such video file")
    if p.suffix.lower() == ".gif":
        x = np.asarray(iio.imread(p, index=None, extension=".gif"))
        if x.ndim == 3:
            x = x[None]
        return x[..., :3]
    import imageio.v2 as iio2

    reader = iio2.get_reader(p, format="FFMPEG")
    try:
        return np.stack([np.asarray(f)[..., :3] for f in reader])
    finally:
        reader.close()
