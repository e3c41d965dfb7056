"""ROS ``map_server`` maps: a YAML file describing an occupancy image.

Pixels are classified as ROS ``map_server`` / Nav2 ``map_io`` do:

* grey level: the mean of the colour channels; in ``trinary`` mode the alpha
  channel is averaged in as well (a map_server quirk kept for compatibility);
* ``trinary`` and ``scale``: ``p = (255 - grey) / 255`` (``grey / 255`` when
  ``negate``); occupied if ``p > occupied_thresh``, free if ``p < free_thresh``,
  otherwise unknown.  In ``scale`` mode a pixel that is not fully opaque is unknown;
* ``raw``: the grey level is the occupancy in percent, 0..100; above 100
  (including 255) is unknown; occupied if ``value >= occupied_thresh * 100``, free
  if ``value <= free_thresh * 100``, unknown in between.  ``negate`` is ignored
  here, as in Nav2, since raw values are not brightness.
"""
from __future__ import annotations

import math
from numbers import Real
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from harmonic_mpi.errors import MapError
from harmonic_mpi.maps.grid import OccupancyGrid
from harmonic_mpi.maps.image import open_image

if TYPE_CHECKING:
    from PIL import Image

MODES = ("trinary", "scale", "raw")


def load_ros_yaml(path, unknown_blocked: bool = True) -> OccupancyGrid:
    """Read a map_server YAML file and its image; unknown cells are blocked if ``unknown_blocked``."""
    path = Path(path)
    spec = _read_yaml(path)
    image_path = _image_path(path, spec)
    resolution = _resolution(path, spec)
    x, y, yaw = _origin(path, spec)
    mode = spec.get("mode", "trinary")
    if mode not in MODES:
        raise MapError(f"{path}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    negate = spec.get("negate", 0)
    if negate not in (0, 1) or not isinstance(negate, Real):
        raise MapError(f"{path}: negate must be 0 or 1, got {negate!r}")
    occupied_t, free_t = _thresholds(path, spec)

    img = open_image(image_path, context=str(path))
    occupied, unknown = _classify(img, mode, bool(negate), occupied_t, free_t)
    meta = {"format": "ros", "image": str(image_path), "mode": mode, "negate": int(negate),
            "occupied_thresh": occupied_t, "free_thresh": free_t,
            "unknown_cells": int(unknown.sum()), "unknown_blocked": unknown_blocked}
    if yaw != 0.0:
        meta["origin_yaw"] = yaw
        meta["note"] = "origin yaw is ignored: the grid is axis-aligned with the world frame"
    return OccupancyGrid(occupied | (unknown & unknown_blocked), resolution=resolution,
                         origin=(x, y), name=path.stem, meta=meta)


def _read_yaml(path: Path) -> dict:
    try:
        spec = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MapError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"{path}: cannot read file: {getattr(e, 'strerror', None) or e}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(e, "problem", None) or "syntax error"
        raise MapError(f"{path}: invalid YAML{where}: {problem}") from None
    if not isinstance(spec, dict):
        raise MapError(f"{path}: expected a YAML mapping of map settings, got {type(spec).__name__}")
    for key in ("image", "resolution", "origin"):
        if key not in spec:
            raise MapError(f"{path}: missing required key '{key}'")
    return spec


def _is_number(value) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)


def _image_path(path: Path, spec: dict) -> Path:
    image = spec["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{path}: image must be a file name, got {image!r}")
    return path.parent / image  # an absolute image path replaces the folder


def _resolution(path: Path, spec: dict) -> float:
    resolution = spec["resolution"]
    if not _is_number(resolution) or resolution <= 0:
        raise MapError(f"{path}: resolution must be a positive number, got {resolution!r}")
    return float(resolution)


def _origin(path: Path, spec: dict) -> tuple[float, float, float]:
    origin = spec["origin"]
    if not isinstance(origin, list) or len(origin) not in (2, 3) or not all(map(_is_number, origin)):
        raise MapError(f"{path}: origin must be a list [x, y] or [x, y, yaw] of numbers, got {origin!r}")
    x, y, yaw = (list(map(float, origin)) + [0.0])[:3]
    return x, y, yaw


def _thresholds(path: Path, spec: dict) -> tuple[float, float]:
    values = {"occupied_thresh": spec.get("occupied_thresh", 0.65),
              "free_thresh": spec.get("free_thresh", 0.196)}
    for key, value in values.items():
        if not _is_number(value) or not 0.0 <= value <= 1.0:
            raise MapError(f"{path}: {key} must be a number in [0, 1], got {value!r}")
    occupied_t, free_t = float(values["occupied_thresh"]), float(values["free_thresh"])
    if free_t >= occupied_t:
        raise MapError(f"{path}: free_thresh ({free_t}) must be below occupied_thresh ({occupied_t})")
    return occupied_t, free_t


def _channels(img: Image.Image) -> tuple[np.ndarray, np.ndarray | None]:
    """Pixel channels as floats 0..255, shape (H, W, C), and the alpha channel or None."""
    if img.mode.startswith("I;16"):
        return np.asarray(img, dtype=np.float64)[..., None] / 257.0, None
    if img.mode not in ("L", "LA", "RGB", "RGBA"):
        has_alpha = "transparency" in img.info or img.mode in ("PA", "La", "RGBa")
        img = img.convert("RGBA" if has_alpha else "RGB")
    pixels = np.asarray(img, dtype=np.float64).reshape(img.height, img.width, -1)
    if img.mode in ("LA", "RGBA"):
        return pixels[..., :-1], pixels[..., -1]
    return pixels, None


def _classify(img: Image.Image, mode: str, negate: bool, occupied_t: float, free_t: float):
    """Boolean (occupied, unknown) arrays following map_server's rules."""
    colour, alpha = _channels(img)
    if mode == "trinary" and alpha is not None:
        grey = np.concatenate([colour, alpha[..., None]], axis=2).mean(axis=2)
    else:
        grey = colour.mean(axis=2)
    if mode == "raw":
        # value / 100 rather than thresh * 100: 65 / 100 == 0.65 exactly, 0.65 * 100 > 65.
        value = np.round(grey) / 100.0
        occupied = (value >= occupied_t) & (value <= 1.0)
        free = value <= free_t
    else:
        p = grey / 255.0 if negate else (255.0 - grey) / 255.0
        occupied, free = p > occupied_t, p < free_t
        if mode == "scale" and alpha is not None:
            opaque = alpha == 255
            occupied, free = occupied & opaque, free & opaque
    return occupied, ~(occupied | free)
