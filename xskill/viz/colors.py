"""One colour per embodiment and per prototype, shared by every view so they can be compared."""

from __future__ import annotations

import colorsys

EMBODIMENT_COLORS = {"robot": (240, 130, 40), "human": (60, 150, 240)}
PREDICTED_COLOR = (230, 60, 180)
PROMPT_COLOR = (60, 200, 120)

GOLDEN_RATIO = 0.618033988749895


def prototype_color(k: int) -> tuple[int, int, int]:
    """Hues a golden-ratio step apart: neighbouring ids get clearly different colours for any K."""
    hue = (k * GOLDEN_RATIO) % 1.0
    lightness = 0.55 if k % 2 else 0.45
    r, g, b = colorsys.hls_to_rgb(hue, lightness, 0.75)
    return int(r * 255), int(g * 255), int(b * 255)
