"""Write the bundled demo map ``maps/office.map``: an office floor with rooms off a
hallway, doorways and furniture.  Deterministic; run it to regenerate the file."""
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


if __name__ == "__main__":
    out = Path(__file__).resolve().parents[1] / "maps" / "office.map"
    save_movingai(OccupancyGrid(office(), name="office"), out)
    print(f"wrote {out}")
