"""The colour bar cvr draws on its images (previews, animations, the comparison figure, the
viewer's frames): the transfer function's colours over the window, each end's value in the
data's units, and the variable's name with its units."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from cvr.metadata import with_units
from cvr.raycast import to_uint8
from cvr.transfer_function import TransferFunction


def legend_text(store, k: int, window: tuple[float, float]) -> tuple[float, float, str]:
    """The colour bar's left and right values in the data's units, and its title (name and units), of
    variable ``k`` of ``store`` (a :class:`cvr.formats.latent.LatentStore`) at ``window``."""
    lo, hi = (float(store.vmin[k]) + w * float(store.span[k]) for w in window)
    return lo, hi, with_units(store.metadata, store.variables[k])


#: the least image height (pixels) that gets a colour bar: below it the bar would cover the volume
LEGEND_MIN_HEIGHT = 96


def with_legend(image: np.ndarray, tf: TransferFunction, legend: tuple[float, float, str] | None) -> Image.Image:
    """The (H, W, 3) image with a colour bar over its bottom rows (the volume fits the frame's
    bounding sphere, so they are the background's; the image keeps its size): the transfer
    function's colours from the window's low end to its high, each end's value in the data's
    units, and the variable with its units. Images under :data:`LEGEND_MIN_HEIGHT` get none."""
    picture = Image.fromarray(to_uint8(image))
    w, h = picture.size
    if legend is None or h < LEGEND_MIN_HEIGHT:
        return picture
    bar, band = 6, 20
    draw = ImageDraw.Draw(picture)
    draw.rectangle((0, h - band, w, h), fill=(255, 255, 255))
    rgb, _ = tf(np.linspace(0.0, 1.0, max(2, w - 8)))
    picture.paste(Image.fromarray(to_uint8(np.repeat(rgb[None], bar, axis=0))), (4, h - band + 1))
    low, high, title = f"{legend[0]:.4g}", f"{legend[1]:.4g}", legend[2]
    y = h - band + bar + 2
    draw.text((4, y), low, fill=(0, 0, 0))
    draw.text((max(4, w - 4 - int(draw.textlength(high))), y), high, fill=(0, 0, 0))
    middle = int(draw.textlength(title))
    if middle < w - 16 - draw.textlength(low) - draw.textlength(high):
        draw.text(((w - middle) // 2, y), title, fill=(0, 0, 0))
    return picture
