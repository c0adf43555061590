"""Hand-made grids written as text, one character a cell: ``#`` WALL, ``.`` FREE, ``?`` UNKNOWN
(``cells``), or any two characters for a mask (``mask``)."""

from __future__ import annotations

import numpy as np

from mars_jax.world import maps

LEGEND = {"#": maps.WALL, ".": maps.FREE, "?": maps.UNKNOWN}


def _rows(text: str) -> list[str]:
    rows = [r.strip() for r in text.strip().splitlines()]
    if len({len(r) for r in rows}) != 1:
        raise ValueError(f"rows of different lengths: {rows}")
    return rows


def cells(text: str) -> np.ndarray:
    """int8[H, W] cell codes of ``text`` (``LEGEND``)."""
    return np.array([[LEGEND[c] for c in r] for r in _rows(text)], np.int8)


def mask(text: str, on: str = "x") -> np.ndarray:
    """bool[H, W]: True where ``text`` has ``on``."""
    return np.array([[c == on for c in r] for r in _rows(text)], bool)
