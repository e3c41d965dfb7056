"""Maps from plain images (``.png``, ``.pgm``: dark is blocked) and NumPy ``.npy`` arrays."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from harmonic_mpi.errors import MapError, UserError
from harmonic_mpi.maps.grid import OccupancyGrid

if TYPE_CHECKING:
    from PIL import Image


def open_image(path: Path, context: str = "") -> "Image.Image":
    """Open and decode an image with Pillow, or raise a one-line MapError.

    ``context`` prefixes the message (e.g. the YAML file that names the image).
    Pillow is imported here: a Moving AI map or an array needs none of it.
    """
    from PIL import Image
    where = f"{context}: " if context else ""
    try:
        with Image.open(path) as img:
            img.load()
            return img
    except FileNotFoundError:
        raise MapError(f"{where}image file {path} not found") from None
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as e:
        raise MapError(f"{where}cannot read image {path}: {_reason(e)}") from None


def _reason(e: Exception) -> str:
    """The first line of an exception's message, for one-line errors."""
    text = getattr(e, "strerror", None) or str(e)
    return text.splitlines()[0] if text else type(e).__name__


def load_image(path, threshold: float = 0.5, unknown_blocked: bool = True) -> OccupancyGrid:
    """A grid from a grey or colour image: ``grey / 255 < threshold`` is blocked.

    Colour is reduced to grey by Pillow's ``L`` conversion.  Fully transparent
    pixels (alpha 0) are unknown: blocked if ``unknown_blocked``, else free.
    """
    if not 0.0 <= threshold <= 1.0:
        raise UserError(f"image threshold must lie in [0, 1], got {threshold}")
    path = Path(path)
    img = open_image(path)
    grey = np.asarray(img.convert("L"), dtype=np.float64) / 255.0
    blocked = grey < threshold
    unknown = _transparent(img)
    blocked[unknown] = unknown_blocked
    return OccupancyGrid(blocked, name=path.stem,
                         meta={"format": "image", "threshold": threshold,
                               "unknown_cells": int(unknown.sum())})


def _transparent(img: "Image.Image") -> np.ndarray:
    if img.mode in ("RGBA", "LA", "PA") or "transparency" in img.info:
        return np.asarray(img.convert("RGBA"))[..., 3] == 0
    return np.zeros((img.height, img.width), dtype=bool)


def load_npy(path) -> OccupancyGrid:
    """A grid from a 2-D ``.npy`` array: bool, or integers/floats that are all 0 or 1 (1 = blocked)."""
    path = Path(path)
    array = _read_npy(path)
    if array.ndim != 2 or 0 in array.shape:
        raise MapError(f"{path}: need a non-empty 2-D array, got shape {array.shape}")
    if array.dtype != bool:
        if array.dtype.kind not in "iuf":
            raise MapError(f"{path}: array dtype {array.dtype} is not bool, integer or float")
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            raise MapError(f"{path}: array contains NaN or infinite values")
        if not np.isin(array, (0, 1)).all():
            raise MapError(f"{path}: array values must be 0 (free) or 1 (blocked)")
    return OccupancyGrid(array != 0, name=path.stem, meta={"format": "npy"})


def _read_npy(path: Path) -> np.ndarray:
    try:
        with open(path, "rb") as f:
            if f.read(6) != b"\x93NUMPY":
                raise MapError(f"{path}: not a .npy file")
            f.seek(0)
            return np.load(f, allow_pickle=False)
    except FileNotFoundError:
        raise MapError(f"{path}: file not found") from None
    except ValueError as e:
        # allow_pickle=False refuses object arrays with a ValueError.
        reason = "object arrays are not allowed" if "pickle" in str(e) else _reason(e)
        raise MapError(f"{path}: cannot read .npy array: {reason}") from None
    except (OSError, EOFError) as e:
        raise MapError(f"{path}: cannot read .npy array: {_reason(e)}") from None
