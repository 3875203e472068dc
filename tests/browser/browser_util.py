"""Helpers shared by the browser tests."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image


def canvas_stats(page: object, selector: str = "#viewer") -> dict[str, float]:
    """Screenshot the canvas and count pixels that differ from its background colour (the top-left pixel)."""
    png = page.locator(selector).screenshot()  # type: ignore[attr-defined]
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)
    background = rgb[0, 0]
    differs = np.abs(rgb - background).max(axis=-1) > 24
    distinct = len({tuple(c) for c in rgb[differs][:: max(1, int(differs.sum()) // 5000 or 1)]})
    return {
        "fraction": float(differs.mean()),
        "pixels": int(differs.sum()),
        "distinct_colours": distinct,
        "background": tuple(int(v) for v in background),
    }


def block_outside(page: object, origin: str) -> list[str]:
    """Abort (and record) every request that leaves the test server: the page must need no network."""
    outside: list[str] = []

    def route(r: object) -> None:
        url = r.request.url  # type: ignore[attr-defined]
        if url.startswith(origin) or url.startswith(("blob:", "data:")):
            r.continue_()  # type: ignore[attr-defined]
        else:
            outside.append(url)
            r.abort()  # type: ignore[attr-defined]

    page.route("**/*", route)  # type: ignore[attr-defined]
    return outside
