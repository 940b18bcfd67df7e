"""MP4 writing: a third-person view beside both wrist fisheye views, H.264 via imageio-ffmpeg."""

from __future__ import annotations

from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np


def compose_frame(third_person: np.ndarray, wrists: list[np.ndarray]) -> np.ndarray:
    """Third-person view (h, w, 3) with the wrist views stacked in a column on its right."""
    h = third_person.shape[0]
    side = h // len(wrists)
    column = np.concatenate([cv2.resize(img, (side, side), interpolation=cv2.INTER_NEAREST) for img in wrists], axis=0)
    if column.shape[0] < h:
        column = np.pad(column, ((0, h - column.shape[0]), (0, 0), (0, 0)))
    frame = np.concatenate([third_person, column], axis=1)
    # H.264 with yuv420p needs even sides.
    return frame[: frame.shape[0] // 2 * 2, : frame.shape[1] // 2 * 2]


# x264 speed preset: "veryfast" encodes a 820x360 frame in about 2/3 of the CPU time of the default
# "medium" and gives a file of about the same size for this content (flat shading, slow motion).
X264_PRESET = "veryfast"


class VideoWriter:
    """Context manager writing RGB frames to an mp4 file (H.264, yuv420p, x264 preset ``preset``)."""

    def __init__(self, path: Path, fps: int, preset: str = X264_PRESET) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = imageio.get_writer(str(self.path), fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=2,
                                          ffmpeg_params=["-preset", preset])
        self.frames = 0

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
