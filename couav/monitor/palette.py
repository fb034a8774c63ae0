"""One colour per UAV, the same on every page, distinct for a fleet of 20 and more.

The first 24 were picked greedily for the largest smallest CIELAB distance among themselves and
from the page's meaning colours (good green, weak amber, bad red), readable on both themes;
beyond them hues go round by the golden angle. A UAV whose id ends in a number ``n`` gets colour
``n - 1`` when free, so ``uav3`` has the same colour in every run.
"""

from __future__ import annotations

import colorsys
import re

PALETTE = (
    "#42c4f0",
    "#aa33ff",
    "#ed97ed",
    "#3377ff",
    "#edac97",
    "#ff0ac2",
    "#9bc322",
    "#e66000",
    "#11d411",
    "#1183d4",
    "#e0528d",
    "#22c3b6",
    "#b968f3",
    "#c38022",
    "#ff0a0a",
    "#ff0aff",
    "#e07552",
    "#ed97b4",
    "#9f8ef6",
    "#c3a822",
    "#97b4ed",
    "#695cff",
    "#ff0a85",
    "#f368dc",
)
_TRAILING = re.compile(r"(\d+)$")


def color(index: int) -> str:
    if index < len(PALETTE):
        return PALETTE[index]
    hue = (index * 137.508) % 360.0 / 360.0
    light = (0.55, 0.68, 0.62)[index % 3]
    r, g, b = colorsys.hls_to_rgb(hue, light, 0.85)
    return f"#{round(r * 255):02x}{round(g * 255):02x}{round(b * 255):02x}"


class Colours:
    """Hands out colour indices: a UAV keeps its colour for the monitor's life."""

    def __init__(self) -> None:
        self._of: dict[str, int] = {}

    def __call__(self, uav_id: str) -> str:
        i = self._of.get(uav_id)
        if i is None:
            taken = set(self._of.values())
            m = _TRAILING.search(uav_id)
            i = int(m.group(1)) - 1 if m and int(m.group(1)) >= 1 else None
            if i is None or i in taken or i > 10_000:
                i = next(k for k in range(len(taken) + 1) if k not in taken)
            self._of[uav_id] = i
        return color(i)
