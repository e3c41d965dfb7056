"""Write the bundled maps (package data, harmonic_mpi/data/): ``office.map`` (96 x 64
cells, the planner's test map) and the demo's floor at robot scale,
``spott_office.yaml`` (ROS map_server,
0.1 m cells, 20 m x 12 m: rooms off a 2 m hallway, 1 m doors, 0.2 m walls,
furniture) with ``spott_office_world.yaml``, the same floor with obstacles the
a-priori map lacks (the simulated robot's world).  Deterministic; run it to
regenerate the files."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from harmonic_mpi.maps import OccupancyGrid, save_movingai  # noqa: E402

W, H = 96, 64


def office() -> np.ndarray:
    b = np.zeros((H, W), dtype=bool)
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    hall_top, hall_bottom = 27, 36                     # hallway rows 28..35
    b[hall_top, :] = b[hall_bottom, :] = True
    for x in range(16, W - 1, 16):                     # room walls
        b[:hall_top, x] = True
        b[hall_bottom:, x] = True
    for k, x0 in enumerate(range(0, W - 1, 16)):       # one doorway per room, 3 cells wide
        door = x0 + 6 + (k % 3) * 2
        b[hall_top, door:door + 3] = False
        b[hall_bottom, door + 2:door + 5] = False
    rng = np.random.default_rng(1996)
    for x0 in range(0, W - 1, 16):                     # desks and cabinets
        for y0, y1 in ((2, hall_top - 3), (hall_bottom + 3, H - 2)):
            for _ in range(2):
                x = x0 + int(rng.integers(3, 11))
                y = int(rng.integers(y0, y1 - 3))
                b[y:y + 3, x:x + 4] = True
    b[30:33, 40:44] = True                              # a column in the hallway
    return b


FLOOR_W, FLOOR_H, RES = 200, 120, 0.1            # cells, cells, metres per cell


def floor() -> np.ndarray:
    """The demo floor at 0.1 m per cell: a 2 m hallway, five 4 m rooms on each side."""
    b = np.zeros((FLOOR_H, FLOOR_W), dtype=bool)
    b[:2, :] = b[-2:, :] = b[:, :2] = b[:, -2:] = True
    top, bottom = 50, 70                               # hallway walls: rows 50-51 and 70-71
    b[top:top + 2, :] = b[bottom:bottom + 2, :] = True
    for x in range(40, FLOOR_W - 2, 40):              # room walls, 0.2 m thick
        b[:top, x:x + 2] = True
        b[bottom:, x:x + 2] = True
    for k, x0 in enumerate(range(0, FLOOR_W - 2, 40)):
        b[top:top + 2, x0 + 14:x0 + 24] = False        # 1 m doors
        b[bottom:bottom + 2, x0 + 16 + 4 * (k % 2):x0 + 26 + 4 * (k % 2)] = False
    rng = np.random.default_rng(1996)
    for x0 in range(0, FLOOR_W - 2, 40):              # desks and cabinets, kept off the doors
        for y0, y1 in ((6, top - 14), (bottom + 14, FLOOR_H - 6)):
            for _ in range(2):
                x = x0 + int(rng.integers(6, 26))
                y = int(rng.integers(y0, y1 - 8))
                b[y:y + 8, x:x + 10] = True
    return b


def floor_world(b: np.ndarray) -> np.ndarray:
    """The floor as it really is: a crate in the hallway (leaving it 1.2 m clear) and
    a cabinet inside a room, neither on the a-priori map."""
    w = b.copy()
    w[52:58, 96:104] = True                            # in the hallway, against its upper wall
    w[80:88, 150:160] = True                           # in a lower room
    return w


def save_ros(blocked: np.ndarray, yaml_path: Path, name: str):
    from PIL import Image
    pgm = yaml_path.with_suffix(".pgm")
    Image.fromarray(np.where(blocked, 0, 254).astype(np.uint8)).save(pgm)
    yaml_path.write_text(f"# {name}: written by scripts/make_office_map.py\n"
                         f"image: {pgm.name}\nresolution: {RES}\norigin: [0.0, 0.0, 0.0]\n"
                         "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n")


if __name__ == "__main__":
    maps = Path(__file__).resolve().parents[1] / "harmonic_mpi" / "data"
    out = maps / "office.map"
    save_movingai(OccupancyGrid(office(), name="office"), out)
    print(f"wrote {out}")
    b = floor()
    save_ros(b, maps / "spott_office.yaml", "the demo floor, a-priori map")
    save_ros(floor_world(b), maps / "spott_office_world.yaml", "the demo floor as it is")
    print(f"wrote {maps / 'spott_office.yaml'} and {maps / 'spott_office_world.yaml'}")
