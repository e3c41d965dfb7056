"""Map loading: every supported file format becomes an :class:`OccupancyGrid`.

Formats by extension: ``.map`` (Moving AI), ``.yaml``/``.yml`` (ROS map_server),
``.png``/``.pgm`` (image, dark = blocked), ``.npy`` (NumPy array, 1 = blocked).
"""
from __future__ import annotations

from pathlib import Path

from harmonic_mpi.errors import MapError
from harmonic_mpi.maps.grid import OccupancyGrid
from harmonic_mpi.maps.image import load_image, load_npy
from harmonic_mpi.maps.movingai import load_movingai, save_movingai
from harmonic_mpi.maps.padding import inflate
from harmonic_mpi.maps.raycast import Raycaster
from harmonic_mpi.maps.ros import load_ros_yaml

__all__ = ["OccupancyGrid", "Raycaster", "inflate", "load_image", "load_map", "load_movingai",
           "load_npy", "load_ros_yaml", "save_movingai"]


def load_map(path, unknown_blocked: bool = True) -> OccupancyGrid:
    """Load a map, choosing the reader by file extension."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".map":
        return load_movingai(path)
    if suffix in (".yaml", ".yml"):
        return load_ros_yaml(path, unknown_blocked=unknown_blocked)
    if suffix in (".png", ".pgm"):
        return load_image(path, unknown_blocked=unknown_blocked)
    if suffix == ".npy":
        return load_npy(path)
    raise MapError(f"{path}: unsupported map format {suffix or '(no extension)'!r}; "
                   "expected .map, .yaml, .yml, .png, .pgm or .npy")
