"""mp4 writing: H.264 through imageio's bundled ffmpeg where it works, else OpenCV's mp4v."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


class VideoWriter:
    """`write(rgb)` frames of a fixed size; `codec` says which encoder was used."""

    def __init__(self, path, fps: float, size_wh: tuple[int, int]):
        self.path, self.fps, self.size_wh = Path(path), float(fps), tuple(size_wh)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.n_frames = 0
        self._iio = self._cv = None
        try:
            import imageio.v2 as iio
            self._iio = iio.get_writer(self.path, fps=self.fps, codec="libx264", quality=8, macro_block_size=1,
                                       pixelformat="yuv420p", ffmpeg_log_level="error")
            self.codec = "h264"
        except Exception:  # noqa: BLE001 - no ffmpeg with libx264: fall back to OpenCV
            self._cv = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size_wh)
            if not self._cv.isOpened():
                raise OSError(f"cannot write video {self.path}: neither imageio-ffmpeg nor OpenCV's mp4v works")
            self.codec = "mp4v"

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape[1::-1] != self.size_wh:
            rgb = cv2.resize(rgb, self.size_wh, interpolation=cv2.INTER_AREA)
        if self._iio is not None:
            self._iio.append_data(np.ascontiguousarray(rgb))
        else:
            self._cv.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.n_frames += 1

    def close(self) -> None:
        if self._iio is not None:
            self._iio.close()
        if self._cv is not None:
            self._cv.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
