"""The evaluation picture: the result with its box and seams, a seam heat map, exemplar beside new region,
and the numbers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from PIL import Image, ImageDraw, ImageFont
from torch import Tensor

from .evaluation import Evaluation

MAX_WIDTH = 768
MARGIN = 10
TITLE = 22
# Heat map colours: seam score 1 (as smooth as the texture) is green, 3 and above is red.
HEAT_LOW, HEAT_HIGH = 1.0, 3.0
SMOOTHING = 9  # pixels of moving average along a seam


@dataclass(frozen=True)
class Report:
    image: Image.Image
    panels: dict[str, tuple[int, int, int, int]]  # panel name -> (x, y, width, height) in `image`


def heat_colour(score: float) -> tuple[int, int, int]:
    t = float(np.clip((score - HEAT_LOW) / (HEAT_HIGH - HEAT_LOW), 0, 1))
    return int(255 * min(1, 2 * t)), int(255 * min(1, 2 * (1 - t))), 0


def _to_pil(rgb: Tensor, scale: float) -> Image.Image:
    image = Image.fromarray((rgb.clamp(0, 1).permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
    if scale != 1:
        image = image.resize((max(1, round(image.width * scale)), max(1, round(image.height * scale))),
                             Image.Resampling.LANCZOS)
    return image


def _seam_line(seam, scale: float) -> tuple[float, float, float, float]:
    if seam.orientation == "vertical":
        return seam.at * scale, seam.start * scale, seam.at * scale, seam.end * scale
    return seam.start * scale, seam.at * scale, seam.end * scale, seam.at * scale


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has only the fixed bitmap font
        return ImageFont.load_default()


def render(result: Tensor, exemplar: Tensor, evaluation: Evaluation) -> Report:
    """The picture for `evaluation` of `result` (3, H, W) against `exemplar` (3, h, w)."""
    _, height, width = result.shape
    scale = min(1.0, MAX_WIDTH / max(width, 2 * exemplar.shape[2] + MARGIN))
    font, small = _font(15), _font(12)
    boxed = _to_pil(result, scale)
    draw = ImageDraw.Draw(boxed)
    if evaluation.exemplar_box is not None:
        x, y, w, h = evaluation.exemplar_box
        draw.rectangle([x * scale, y * scale, (x + w) * scale - 1, (y + h) * scale - 1], outline=(0, 255, 0),
                       width=2)
    for seam in evaluation.seams:
        if seam.orientation == "boundary":
            for px, py, _ in evaluation.profiles[seam.name].tolist():
                draw.point((px * scale, py * scale), fill=(255, 0, 255))
        else:
            draw.line(_seam_line(seam, scale), fill=(255, 0, 255), width=1)

    heat = Image.blend(_to_pil(result, scale), Image.new("RGB", boxed.size, (0, 0, 0)), 0.6)
    draw = ImageDraw.Draw(heat)
    for seam in evaluation.seams:
        profile = evaluation.profiles[seam.name]
        if seam.orientation == "boundary":
            for px, py, ratio in profile.tolist():
                r = max(1, round(2 * scale))
                draw.ellipse((px * scale - r, py * scale - r, px * scale + r, py * scale + r), fill=heat_colour(ratio))
            continue
        kernel = torch.ones(1, 1, SMOOTHING) / SMOOTHING
        smooth = torch.nn.functional.conv1d(profile[None, None], kernel, padding=SMOOTHING // 2)[0, 0]
        x0, y0, x1, y1 = _seam_line(seam, scale)
        n = len(smooth)
        for i in range(n):
            t0, t1 = i / n, (i + 1) / n
            draw.line((x0 + (x1 - x0) * t0, y0 + (y1 - y0) * t0, x0 + (x1 - x0) * t1, y0 + (y1 - y0) * t1),
                      fill=heat_colour(float(smooth[i])), width=max(3, round(6 * scale)))

    side = _side_by_side(result, exemplar, evaluation.synthesized, scale)
    lines = [
        f"gram  {evaluation.gram:.3e}   paper loss (eq. 2) of the new region; 0 = same statistics",
        f"swd   {evaluation.swd:.3e}   sliced Wasserstein of VGG features; 0 = same distribution",
        f"lbp   {evaluation.lbp:.4f}   chi-square of local binary patterns; 0 = same micro-structure",
        f"copy  {evaluation.copy:.3f}   fraction of new 8x8 patches copied verbatim",
        f"seam  {evaluation.seam_mean:.2f} mean, {evaluation.seam_worst:.2f} worst   1.0 = as smooth as "
        "the texture itself",
    ] + [f"      {s.name}: {s.score:.2f}" for s in evaluation.seams]
    if evaluation.seconds is not None:
        lines.append(f"time  {evaluation.seconds:.1f} s   peak memory {evaluation.peak_memory_mb:.0f} MB")
    text_height = 20 * len(lines) + MARGIN

    panels = [("result", "result: exemplar box (green), seams (magenta)", boxed),
              ("seam heat map", f"seam discontinuity: green {HEAT_LOW:g} (smooth) to red {HEAT_HIGH:g}+", heat),
              ("exemplar | new region", "exemplar | new region (same scale)", side)]
    total_width = max(MAX_WIDTH // 2, max(p[2].width for p in panels)) + 2 * MARGIN
    total_height = sum(TITLE + p[2].height + MARGIN for p in panels) + TITLE + text_height + MARGIN
    sheet = Image.new("RGB", (total_width, total_height), (32, 32, 32))
    draw = ImageDraw.Draw(sheet)
    boxes = {}
    top = MARGIN
    for name, title, image in panels:
        draw.text((MARGIN, top), title, fill=(230, 230, 230), font=font)
        sheet.paste(image, (MARGIN, top + TITLE))
        boxes[name] = (MARGIN, top + TITLE, image.width, image.height)
        top += TITLE + image.height + MARGIN
    draw.text((MARGIN, top), "numbers", fill=(230, 230, 230), font=font)
    for i, line in enumerate(lines):
        draw.text((MARGIN, top + TITLE + 20 * i), line, fill=(200, 200, 200), font=small)
    boxes["numbers"] = (MARGIN, top + TITLE, total_width - 2 * MARGIN, text_height)
    return Report(sheet, boxes)


def _side_by_side(result: Tensor, exemplar: Tensor, synthesized: np.ndarray, scale: float) -> Image.Image:
    """The exemplar and the bounding box of the new region, at the same scale."""
    rows, cols = np.nonzero(synthesized)
    region = result[:, rows.min(): rows.max() + 1, cols.min(): cols.max() + 1]
    left, right = _to_pil(exemplar, scale), _to_pil(region, scale)
    out = Image.new("RGB", (left.width + MARGIN + right.width, max(left.height, right.height)), (32, 32, 32))
    out.paste(left, (0, 0))
    out.paste(right, (left.width + MARGIN, 0))
    return out


def stacked(images: list[Image.Image]) -> Image.Image:
    """Pictures one above the other (a material's maps), on white."""
    if len(images) == 1:
        return images[0]
    out = Image.new("RGB", (max(i.width for i in images), sum(i.height for i in images) + MARGIN * (len(images) - 1)),
                    "white")
    y = 0
    for image in images:
        out.paste(image, (0, y))
        y += image.height + MARGIN
    return out
