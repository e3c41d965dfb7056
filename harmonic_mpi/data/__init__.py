"""The bundled maps, shipped as package data so that every command finds them from any
folder, after an editable or a wheel install (scripts/make_office_map.py writes them):

- ``office.map``: 96 x 64 cells, Moving AI format, the planner's test map;
- ``spott_office.yaml`` (+ .pgm): the demo floor at 0.1 m, the a-priori map;
- ``spott_office_world.yaml`` (+ .pgm): the same floor as it is, the robot's world.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

OFFICE = "office.map"
DEMO_FLOOR = "spott_office.yaml"
DEMO_WORLD = "spott_office_world.yaml"


def path(name: str) -> Path:
    """The file system path of the bundled map ``name`` (one of the names above; the
    caller's map loader reports a missing file). A ROS map's .yaml names its image
    beside it, so this is a real file, not a zip member: pip installs packages unzipped."""
    return Path(str(resources.files(__name__) / name))
