"""The frames of `pamae video`: agentview | wrist side by side with a band below (step, phase
label, dominant expert, g_t bar, phase timeline, caption), and the MP4 writer.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from pamae.common.atomic import atomic_file

PHASE_NAMES = ("pre-contact", "contact", "post-contact")  # paper Sec. III-C


PHASE_COLORS = ((66, 133, 244), (251, 140, 0), (52, 168, 83))


def wrap(text: str, font: ImageFont.FreeTypeFont, width: int) -> list[str]:
    """`text` broken at spaces into lines no wider than `width` pixels (a long word stays whole)."""
    lines: list[str] = []
    for word in text.split(" "):
        if lines and font.getlength(f"{lines[-1]} {word}") <= width:
            lines[-1] = f"{lines[-1]} {word}"
        else:
            lines.append(word)
    return lines


class Overlay:
    """The band under the camera images: per-frame labels, a phase timeline and the caption.

    Rows: phase label | dominant expert, g_t with a bar | step, the timeline (one column per
    step, coloured by phase, with a cursor), then the caption's parts, each wrapped to the
    width. A pair that does not fit one row (small frames) takes two; every frame's band is
    the same size.
    """

    MARGIN = 3

    def __init__(self, width: int, size: int, phases: np.ndarray, caption: list[tuple[str, bool]]):
        self.width, self.phases = width, phases
        self.font = ImageFont.load_default(size=int(np.clip(size // 10, 8, 16)))
        self.row = int(self.font.getbbox("Ag")[3]) + 3
        inner = width - 2 * self.MARGIN
        widest = (
            ("phase 2 post-contact", "expert 5"),
            ("g_t 1.00 " + "m" * 6, f"t {len(phases)}/{len(phases)}"),
        )
        self.split = [self.font.getlength(a) + self.font.getlength(b) + 8 > inner for a, b in widest]
        # caption: (text, red) parts, each wrapped to the width
        self.caption = [(line, red) for text, red in caption for line in wrap(text, self.font, inner)]
        self.timeline_y = (sum(self.split) + 2) * self.row + 2
        self.band = self.timeline_y + 6 + len(self.caption) * self.row + 2
        self.band += (size + self.band) % 2  # H.264 yuv420p needs even sides
        strip = np.array([PHASE_COLORS[p] for p in phases], dtype=np.uint8)
        columns = np.minimum((np.arange(width) * len(phases)) // width, len(phases) - 1)
        self.timeline = np.repeat(strip[columns][None], 4, axis=0)

    def frame(
        self, cameras: np.ndarray, t: int, steps: int, phase: int, expert: int, gripper: float
    ) -> np.ndarray:
        band = Image.new("RGB", (self.width, self.band), (24, 24, 24))
        draw, font, row, x = ImageDraw.Draw(band), self.font, self.row, self.MARGIN
        y = 2

        def pair(left: str, right: str, split: bool) -> None:
            nonlocal y
            draw.text((x + row - 2, y), left, fill="white", font=font)
            if split:
                y += row
            draw.text((self.width - x - font.getlength(right), y), right, fill="white", font=font)
            y += row

        draw.rectangle((x, y + 2, x + row - 6, y + row - 4), fill=PHASE_COLORS[phase])
        pair(f"phase {phase} {PHASE_NAMES[phase]}", f"expert {expert if expert >= 0 else '-'}", self.split[0])
        left, right = (
            x + row - 2 + font.getlength("g_t 0.00 "),
            x + row - 2 + font.getlength("g_t 1.00 " + "m" * 6),
        )
        draw.rectangle((left, y + 3, right, y + row - 3), outline=(160, 160, 160))
        draw.rectangle((left, y + 3, left + (right - left) * gripper, y + row - 3), fill=(200, 200, 200))
        pair(f"g_t {gripper:.2f}", f"t {t}/{steps}", self.split[1])
        for index, (line, red) in enumerate(self.caption):
            color = (255, 90, 90) if red else (210, 210, 210)
            draw.text((x, self.timeline_y + 6 + index * row), line, fill=color, font=font)
        band = np.asarray(band).copy()
        band[self.timeline_y : self.timeline_y + 4] = self.timeline
        cursor = min(t * self.width // max(steps, 1), self.width - 1)
        band[self.timeline_y - 1 : self.timeline_y + 5, cursor] = 255
        return np.concatenate([cameras, band], axis=0)


def write_mp4(frames: list[np.ndarray], out: Path, fps: float) -> None:
    """H.264 yuv420p MP4 (browsers and players read it), written atomically."""
    import imageio.v2 as imageio

    with atomic_file(out, overwrite=True) as tmp:
        part = tmp.with_name(tmp.name + ".mp4")  # ffmpeg picks the container by the extension
        try:
            writer = imageio.get_writer(
                part,
                format="FFMPEG",
                fps=fps,
                codec="libx264",
                pixelformat="yuv420p",
                macro_block_size=1,  # the frames already have even sides; no rescaling
                ffmpeg_log_level="error",
                output_params=["-movflags", "+faststart", "-threads", "1"],
            )
            with writer:
                for frame in frames:
                    writer.append_data(frame)
            os.replace(part, tmp)
        finally:
            part.unlink(missing_ok=True)
