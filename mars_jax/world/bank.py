"""A bank of the user's own maps: occupancy grids read from files and made into worlds.

Readable files:

- a ROS ``map_server`` map: its YAML (``image``, ``resolution``, ``occupied_thresh``,
  ``free_thresh``, ``negate``; ``mode`` trinary, scale or raw; the image path relative to the
  YAML), with its PGM or PNG image;
- a PGM or PNG image alone, read with ``map_server``'s default thresholds (occupied above 0.65,
  free below 0.196, dark is occupied);
- a NumPy ``.npy`` grid: bool (True is WALL); integers 0 / 1 / 2 as this library's cell codes
  (UNKNOWN / FREE / WALL, what ``np.save`` of a world writes); other integers as a ROS
  OccupancyGrid (-1 unknown, 0-100 percent occupied, thresholded like an image); floats as the
  chance of being occupied (NaN unknown).

Each map becomes a world of side ``size`` (``to_world``): cut to its known part (the box of
its FREE cells, one pixel of margin), unknown cells WALL, padded with WALL to a square (bottom
and right), resampled (shrinking, a cell is WALL where any pixel it overlaps is, so thin walls
survive; growing, a cell takes the pixel under its centre, so thin corridors survive), its
outer ring set to WALL, and only its largest connected FREE region kept FREE, so every FREE
cell is reachable as in the generated worlds. Loading runs on the host (NumPy, file I/O) once
per run; the worlds then go into ``EnvParams.maze_bank``.
"""

from __future__ import annotations

import collections
import functools
from pathlib import Path

import numpy as np

from mars_jax.world.maps import FREE, UNKNOWN, WALL

IMAGE_SUFFIXES = (".pgm", ".png")
SUFFIXES = (".yaml", ".yml", *IMAGE_SUFFIXES, ".npy")
DEFAULT_OCCUPIED = 0.65  # map_server's defaults
DEFAULT_FREE = 0.196
MODES = ("trinary", "scale", "raw")


class MapError(ValueError):
    """A map file that cannot be read or makes no world; the message names the file."""


def read(path: str | Path) -> np.ndarray:
    """The map of one file as int8[H, W] of UNKNOWN / FREE / WALL, at the file's resolution."""
    path = Path(path)
    if not path.is_file():
        raise MapError(f"map {path}: no such file")
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return _read_yaml(path)
    if suffix in IMAGE_SUFFIXES:
        return _classify_image(_read_image(path), DEFAULT_OCCUPIED, DEFAULT_FREE, False, "trinary", path)
    if suffix == ".npy":
        return _read_npy(path)
    raise MapError(f"map {path}: unknown kind {suffix!r} (readable: {', '.join(SUFFIXES)})")


def to_world(cells: np.ndarray, size: int, name: str = "map") -> np.ndarray:
    """int8[size, size] FREE / WALL: ``cells`` (UNKNOWN / FREE / WALL) made a world (above)."""
    rows, cols = np.nonzero(cells == FREE)
    if rows.size:  # the map's known part (map_saver writes the whole grid around it), one cell of margin
        cells = cells[max(rows.min() - 1, 0) : rows.max() + 2, max(cols.min() - 1, 0) : cols.max() + 2]
    wall = cells != FREE
    h, w = wall.shape
    side = max(h, w)
    square = np.ones((side, side), bool)
    square[:h, :w] = wall
    grid = _resample_any(square, size)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = True
    keep = _largest_region(~grid)
    if not keep.any():
        raise MapError(f"{name}: no FREE cell is left at size {size} (walls cover the map)")
    return np.where(keep, FREE, WALL).astype(np.int8)


def load(path: str | Path, size: int) -> np.ndarray:
    """One map file as a world int8[size, size] (``read``, then ``to_world``)."""
    return to_world(read(path), size, f"map {path}")


def map_files(spec: str | Path) -> list[Path]:
    """The map files ``spec`` names: a file, a folder (its readable files, sorted) or several of
    these joined by commas. Each map is read once: a file named twice (say a folder and a file
    in it) once, and an image a YAML among them names through that YAML only."""
    found: list[Path] = []
    for part in str(spec).split(","):
        part = part.strip()
        if not part:
            continue
        p = Path(part)
        if p.is_dir():
            found += sorted(f for f in p.iterdir() if f.suffix.lower() in SUFFIXES and f.is_file())
        elif p.is_file():
            found.append(p)
        else:
            raise MapError(f"map {p}: no such file or folder")
    named = {_image_of(f) for f in found if f.suffix.lower() in (".yaml", ".yml")}
    files, seen = [], set()
    for f in found:
        if f.resolve() not in named and f.resolve() not in seen:
            seen.add(f.resolve())
            files.append(f)
    if not files:
        raise MapError(f"maps {str(spec)!r}: no map file found (readable: {', '.join(SUFFIXES)})")
    return files


def load_bank(spec: str | Path, size: int) -> np.ndarray:
    """Every map ``spec`` names (``map_files``) as worlds int8[n, size, size], for
    ``EnvParams.maze_bank``."""
    return np.stack([load(f, size) for f in map_files(spec)])


@functools.lru_cache(maxsize=16)
def cached_bank(spec: str, size: int) -> np.ndarray:
    """``load_bank(spec, size)``, read once per process (read-only)."""
    worlds = load_bank(spec, size)
    worlds.flags.writeable = False
    return worlds


def _image_of(yaml_path: Path) -> Path | None:
    try:
        meta = _yaml_meta(yaml_path)
    except MapError:
        return None
    return (yaml_path.parent / str(meta.get("image", ""))).resolve()


def _resample_any(wall: np.ndarray, size: int) -> np.ndarray:
    """bool[size, size]: shrinking, a cell is True where any pixel of the square ``wall`` it
    overlaps is (thin walls survive); growing, each cell takes the pixel under its centre (thin
    corridors survive)."""
    n = wall.shape[0]
    if n <= size:
        idx = ((2 * np.arange(size) + 1) * n) // (2 * size)
        return wall[np.ix_(idx, idx)]
    i = np.arange(size)
    lo = (i * n) // size
    hi = np.maximum(-((-(i + 1) * n) // size), lo + 1)  # ceil((i + 1) * n / size), exclusive
    # prefix sums over rows then columns: a block holds a WALL when its sum is positive
    s = np.zeros((n + 1, n + 1), np.int64)
    s[1:, 1:] = np.cumsum(np.cumsum(wall, 0), 1)
    total = s[hi][:, hi] - s[lo][:, hi] - s[hi][:, lo] + s[lo][:, lo]
    return total > 0


def _largest_region(free: np.ndarray) -> np.ndarray:
    """bool[H, W]: the largest 4-connected region of ``free`` (the first found of equal ones),
    by a breadth-first flood from each unlabelled FREE cell in row-major order (host NumPy:
    maps load once per run, and each size would compile ``regions.largest`` anew)."""
    h, w = free.shape
    flat = free.reshape(-1)
    label = np.full(h * w, -1, np.int64)
    best, best_size, current = -1, 0, 0
    for start in np.flatnonzero(flat):
        if label[start] >= 0:
            continue
        label[start] = current
        queue, size = collections.deque([start]), 0
        while queue:
            cell = queue.popleft()
            size += 1
            r, c = divmod(cell, w)
            for near, ok in (
                (cell - w, r > 0),
                (cell + w, r < h - 1),
                (cell - 1, c > 0),
                (cell + 1, c < w - 1),
            ):
                if ok and flat[near] and label[near] < 0:
                    label[near] = current
                    queue.append(near)
        if size > best_size:
            best, best_size = current, size
        current += 1
    return (label == best).reshape(h, w) if best >= 0 else np.zeros_like(free)


def _yaml_meta(path: Path) -> dict:
    import yaml

    try:
        meta = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise MapError(f"map {path}: not a readable YAML file ({type(e).__name__})") from None
    if not isinstance(meta, dict):
        raise MapError(f"map {path}: a map_server YAML is a mapping with an 'image' key")
    return meta


def _read_yaml(path: Path) -> np.ndarray:
    meta = _yaml_meta(path)
    if "image" not in meta:
        raise MapError(f"map {path}: no 'image' key (a map_server YAML names its image)")
    occupied = _fraction(meta, "occupied_thresh", DEFAULT_OCCUPIED, path)
    free = _fraction(meta, "free_thresh", DEFAULT_FREE, path)
    if not free < occupied:
        raise MapError(f"map {path}: free_thresh ({free}) must be below occupied_thresh ({occupied})")
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapError(f"map {path}: negate must be 0 or 1, got {negate!r}")
    mode = meta.get("mode", "trinary")
    if mode not in MODES:
        raise MapError(f"map {path}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    resolution = meta.get("resolution", 1.0)
    if isinstance(resolution, bool) or not isinstance(resolution, int | float) or not resolution > 0:
        raise MapError(f"map {path}: resolution must be a positive number, got {resolution!r}")
    image = path.parent / str(meta["image"])
    if not image.is_file():
        raise MapError(f"map {path}: its image {image} does not exist")
    if image.suffix.lower() not in IMAGE_SUFFIXES:
        raise MapError(f"map {path}: its image {image} is not a PGM or PNG file")
    return _classify_image(_read_image(image), occupied, free, bool(negate), mode, image)


def _fraction(meta: dict, key: str, default: float, path: Path) -> float:
    v = meta.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
        raise MapError(f"map {path}: {key} must be a number in [0, 1], got {v!r}")
    return float(v)


def _read_image(path: Path) -> tuple[np.ndarray, float]:
    """(pixel values float64[H, W], the largest value the image can hold): colour channels
    averaged (palette images as their RGB colours), alpha ignored."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("P", "PA"):
                im = im.convert("RGB")
            elif im.mode not in ("1", "L", "LA", "RGB", "RGBA", "I") and not im.mode.startswith("I;16"):
                im = im.convert("L")  # float and other images: their grey levels
            mode = im.mode
            a = np.asarray(im)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise MapError(f"map {path}: not a readable image ({type(e).__name__})") from None
    if a.size == 0:
        raise MapError(f"map {path}: the image is empty")
    if a.ndim == 3:
        a = a[..., : 3 if a.shape[-1] >= 3 else 1].mean(-1)
    # 16-bit images open as "I;16" or, in newer Pillow, as 32-bit "I" scaled to 0-65535
    top = 1.0 if mode == "1" else 65535.0 if mode.startswith("I") else 255.0
    return np.asarray(a, np.float64), top


def _classify_image(
    image: tuple[np.ndarray, float], occupied: float, free: float, negate: bool, mode: str, path: Path
) -> np.ndarray:
    """map_server's rule on an image (values, top): occupancy p = (top - value) / top (value /
    top if ``negate``); WALL above ``occupied``, FREE below ``free``, UNKNOWN between. ``raw``
    mode: the pixel's value is the OccupancyGrid's (0-100 percent, more is unknown)."""
    value, top = image
    if mode == "raw":
        return _classify_grid(np.rint(value).astype(np.int64), occupied, free, path)
    p = value / top if negate else (top - value) / top
    return _classes(p > occupied, p < free)


def _classify_grid(grid: np.ndarray, occupied: float, free: float, path: Path) -> np.ndarray:
    """A ROS OccupancyGrid's values (-1 unknown, 0-100 percent occupied)."""
    known = (grid >= 0) & (grid <= 100)
    p = np.where(known, grid, 0) / 100.0
    return _classes(known & (p > occupied), known & (p < free))


def _classes(wall: np.ndarray, free: np.ndarray) -> np.ndarray:
    out = np.full(wall.shape, UNKNOWN, np.int8)
    out[free] = FREE
    out[wall] = WALL
    return out


def _read_npy(path: Path) -> np.ndarray:
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise MapError(f"map {path}: not a readable .npy file ({type(e).__name__})") from None
    if not isinstance(a, np.ndarray):  # an .npz archive under an .npy name
        raise MapError(f"map {path}: not a single .npy array (an archive of {len(a.files)})")
    if a.ndim != 2 or 0 in a.shape:
        raise MapError(f"map {path}: an occupancy grid is 2-D, got shape {a.shape}")
    if a.dtype == np.bool_:
        return _classes(a, ~a)
    if np.issubdtype(a.dtype, np.integer):
        if np.isin(a, (UNKNOWN, FREE, WALL)).all():
            return a.astype(np.int8)
        if a.min() < -1 or a.max() > 100:
            raise MapError(
                f"map {path}: integer grids hold 0/1/2 (unknown/FREE/WALL) or -1..100 "
                f"(an OccupancyGrid), got values in [{a.min()}, {a.max()}]"
            )
        return _classify_grid(a.astype(np.int64), DEFAULT_OCCUPIED, DEFAULT_FREE, path)
    if np.issubdtype(a.dtype, np.floating):
        known = ~np.isnan(a)
        if (a[known] < 0).any() or (a[known] > 1).any():
            raise MapError(f"map {path}: float grids hold chances of being occupied in [0, 1]")
        return _classes(known & (a > DEFAULT_OCCUPIED), known & (a < DEFAULT_FREE))
    raise MapError(f"map {path}: unsupported dtype {a.dtype} (bool, integer or float grids)")
