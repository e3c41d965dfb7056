"""Map loaders, world/cell transforms and configuration-space padding."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from harmonic_mpi.errors import MapError, UserError
from harmonic_mpi.maps import (OccupancyGrid, inflate, load_image, load_map, load_movingai,
                               load_npy, load_ros_yaml, save_movingai)

MOVINGAI_DIR = Path(__file__).resolve().parents[2] / "shared" / "maps" / "movingai"
NO_REAL_MAPS = f"real Moving AI maps not found at {MOVINGAI_DIR} (shared/ beside the repo is absent)"

SMALL_MAP = "type octile\nheight 3\nwidth 4\nmap\n.@..\nGSOT\n...W\n"
SMALL_BLOCKED = np.array([[0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]], dtype=bool)


def write(path: Path, text: str, newline: str = "\n") -> Path:
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def expect_map_error(path, *fragments, loader=load_map, **kwargs):
    with pytest.raises(MapError) as info:
        loader(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


# ----------------------------------------------------------------- Moving AI


def test_movingai_small_map(tmp_path):
    grid = load_movingai(write(tmp_path / "small.map", SMALL_MAP))
    assert (grid.height, grid.width) == (3, 4)
    np.testing.assert_array_equal(grid.blocked, SMALL_BLOCKED)
    assert grid.resolution == 1.0 and grid.origin == (0.0, 0.0) and grid.name == "small"


@pytest.mark.parametrize("text, newline", [
    ("height 3\nwidth 4\nmap\n.@..\nGSOT\n...W\n", "\n"),                    # no type line
    ("width 4\ntype octile\nheight 3\nmap\n.@..\nGSOT\n...W\n", "\n"),       # reordered
    (SMALL_MAP, "\r\n"),                                                     # CRLF
    ("type octile  \nheight 3 \nwidth\t4\nmap \n.@..  \nGSOT\t\n...W\n\n\n", "\n"),  # whitespace
    ("type tile\nheight 3\nwidth 4\nmap\n.@..\nGSOT\n...W", "\n"),           # other type, no final EOL
])
def test_movingai_header_variants(tmp_path, text, newline):
    grid = load_movingai(write(tmp_path / "variant.map", text, newline))
    np.testing.assert_array_equal(grid.blocked, SMALL_BLOCKED)


@pytest.mark.parametrize("text, problem", [
    ("type octile\nheight 3\nwidth 4\n.@..\n", "no 'map' line"),
    ("type octile\nwidth 4\nmap\n.@..\n", "no 'height' line"),
    ("type octile\nheight 1\nmap\n.@..\n", "no 'width' line"),
    ("height three\nwidth 4\nmap\n.@..\n", "height must be a positive integer, got 'three'"),
    ("height 1\nwidth 4.5\nmap\n.@..\n", "width must be a positive integer, got '4.5'"),
    ("height 0\nwidth 4\nmap\n", "height must be a positive integer, got '0'"),
    ("height 1\nwidth -4\nmap\n....\n", "width must be a positive integer, got '-4'"),
    ("height 3\nwidth 4\nmap\n....\n....\n", "only 2 map rows, header says height 3"),
    ("height 2\nwidth 4\nmap\n....\n....\n....\n", "3 map rows, header says height 2"),
    ("height 3\nwidth 4\nmap\n....\n...\n....\n", "row 1 (line 5) has 3 characters, header says width 4"),
    ("height 2\nwidth 4\nmap\n....\n.....\n", "row 1 (line 5) has 5 characters, header says width 4"),
    ("height 2\nwidth 4\nmap\n....\n..x.\n", "row 1, column 2: unknown map character 'x'"),
])
def test_movingai_bad_files(tmp_path, text, problem):
    expect_map_error(write(tmp_path / "bad.map", text), "bad.map", problem, loader=load_movingai)


def test_movingai_missing_and_unreadable(tmp_path):
    expect_map_error(tmp_path / "nothing.map", "nothing.map", "file not found")
    (tmp_path / "folder.map").mkdir()
    expect_map_error(tmp_path / "folder.map", "folder.map", "cannot read file")
    (tmp_path / "binary.map").write_bytes(b"\xff\xfe\x00\x81")
    expect_map_error(tmp_path / "binary.map", "binary.map", "not a text file")


def test_save_movingai_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    grid = OccupancyGrid(rng.random((7, 11)) < 0.3)
    save_movingai(grid, tmp_path / "out.map")
    text = (tmp_path / "out.map").read_text()
    assert text.startswith("type octile\nheight 7\nwidth 11\nmap\n")
    np.testing.assert_array_equal(load_movingai(tmp_path / "out.map").blocked, grid.blocked)


def real_maps():
    if not MOVINGAI_DIR.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason=NO_REAL_MAPS))]
    return sorted(MOVINGAI_DIR.glob("*.map"))


def header_size(path: Path) -> tuple[int, int]:
    words = dict(line.split()[:2] for line in path.read_text().splitlines()[:4] if len(line.split()) == 2)
    return int(words["height"]), int(words["width"])


@pytest.mark.parametrize("path", real_maps(), ids=lambda p: p.stem if p else "absent")
def test_real_movingai_maps(path):
    grid = load_map(path)
    assert (grid.height, grid.width) == header_size(path)
    assert grid.name == path.stem
    lines = path.read_text().splitlines()
    rows = lines[lines.index("map") + 1:]
    expected = np.array([[c in "@OTW" for c in row] for row in rows[:grid.height]])
    np.testing.assert_array_equal(grid.blocked, expected)


@pytest.mark.skipif(not MOVINGAI_DIR.is_dir(), reason=NO_REAL_MAPS)
@pytest.mark.parametrize("stem, height, width", [
    ("maze-128-128-1", 128, 128), ("den520d", 257, 256), ("lak503d", 194, 194),
    ("brc202d", 481, 530), ("AR0603SR", 512, 512)])
def test_known_real_map_sizes(stem, height, width):
    grid = load_movingai(MOVINGAI_DIR / f"{stem}.map")
    assert (grid.height, grid.width) == (height, width)


# ----------------------------------------------------------------- ROS YAML


def write_ros(tmp_path: Path, pixels, name="map", image="map.png", **keys) -> Path:
    """A ROS map: ``pixels`` saved as ``image`` next to ``name``.yaml with ``keys``."""
    pixels = np.asarray(pixels, dtype=np.uint8)
    Image.fromarray(pixels).save(tmp_path / image)
    spec = {"image": image, "resolution": 0.05, "origin": [0.0, 0.0, 0.0], **keys}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


# p = (255 - v) / 255:  0 -> 1.0 occupied, 254 -> 0.004 free, 205 -> 0.196 unknown (not < 0.196).
TRINARY = [[0, 254, 205], [255, 100, 180]]


def test_ros_trinary_defaults(tmp_path):
    grid = load_ros_yaml(write_ros(tmp_path, TRINARY), unknown_blocked=False)
    # 100 -> p 0.608 (unknown), 180 -> p 0.294 (unknown)
    np.testing.assert_array_equal(grid.blocked, [[1, 0, 0], [0, 0, 0]])
    assert grid.meta["unknown_cells"] == 3 and grid.meta["mode"] == "trinary"
    assert grid.meta["occupied_thresh"] == 0.65 and grid.meta["free_thresh"] == 0.196
    blocked = load_ros_yaml(write_ros(tmp_path, TRINARY), unknown_blocked=True).blocked
    np.testing.assert_array_equal(blocked, [[1, 0, 1], [0, 1, 1]])


def test_ros_thresholds_and_negate(tmp_path):
    path = write_ros(tmp_path, TRINARY, occupied_thresh=0.5, free_thresh=0.25)
    np.testing.assert_array_equal(load_ros_yaml(path, unknown_blocked=False).blocked,
                                  [[1, 0, 0], [0, 1, 0]])
    assert load_ros_yaml(path).meta["unknown_cells"] == 1  # 180 -> p 0.294
    negated = load_ros_yaml(write_ros(tmp_path, TRINARY, negate=1), unknown_blocked=False)
    # p = v / 255: 254, 205, 255 occupied; 0 free; 100 (0.39) and 180 (0.71 > 0.65) ...
    np.testing.assert_array_equal(negated.blocked, [[0, 1, 1], [1, 0, 1]])
    assert negated.meta["unknown_cells"] == 1


def test_ros_raw_mode(tmp_path):
    raw = [[0, 19, 20, 64], [65, 100, 101, 255]]
    grid = load_ros_yaml(write_ros(tmp_path, raw, mode="raw", negate=1), unknown_blocked=False)
    # free <= 19.6, occupied >= 65, 20..64 unknown, > 100 unknown; negate ignored in raw.
    np.testing.assert_array_equal(grid.blocked, [[0, 0, 0, 0], [1, 1, 0, 0]])
    assert grid.meta["unknown_cells"] == 4
    np.testing.assert_array_equal(load_ros_yaml(write_ros(tmp_path, raw, mode="raw")).blocked,
                                  [[0, 0, 1, 1], [1, 1, 1, 1]])


def test_ros_scale_mode_treats_translucent_as_unknown(tmp_path):
    rgba = np.zeros((1, 3, 4), dtype=np.uint8)
    rgba[0, :, :3] = [[254] * 3, [254] * 3, [0] * 3]
    rgba[0, :, 3] = [255, 128, 255]
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    (tmp_path / "a.yaml").write_text("image: a.png\nresolution: 1\norigin: [0, 0, 0]\nmode: scale\n")
    grid = load_ros_yaml(tmp_path / "a.yaml", unknown_blocked=False)
    np.testing.assert_array_equal(grid.blocked, [[0, 0, 1]])
    assert grid.meta["unknown_cells"] == 1


def test_ros_colour_channels_are_averaged(tmp_path):
    rgb = np.array([[[255, 255, 0], [0, 0, 255]]], dtype=np.uint8)  # means 170 and 85
    Image.fromarray(rgb, "RGB").save(tmp_path / "c.png")
    (tmp_path / "c.yaml").write_text("image: c.png\nresolution: 1\norigin: [0, 0, 0]\n"
                                     "occupied_thresh: 0.6\nfree_thresh: 0.4\n")
    # p = 85/255 = 0.33 free, p = 170/255 = 0.67 occupied
    np.testing.assert_array_equal(load_ros_yaml(tmp_path / "c.yaml").blocked, [[0, 1]])
    # trinary averages alpha in (map_server): white at alpha 0 -> mean 191 -> p 0.25 unknown
    rgba = np.array([[[255, 255, 255, 0], [255, 255, 255, 255]]], dtype=np.uint8)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "d.png")
    (tmp_path / "d.yaml").write_text("image: d.png\nresolution: 1\norigin: [0, 0, 0]\n")
    grid = load_ros_yaml(tmp_path / "d.yaml", unknown_blocked=True)
    np.testing.assert_array_equal(grid.blocked, [[1, 0]])


def test_ros_world_frame(tmp_path):
    path = write_ros(tmp_path, np.full((4, 6), 254), origin=[-3.2, 1.5, 0.0], resolution=0.05)
    grid = load_ros_yaml(path)
    assert grid.resolution == 0.05 and grid.origin == (-3.2, 1.5)
    wx, wy = grid.cell_to_world(0, grid.height - 1)  # lower-left pixel
    assert wx == pytest.approx(-3.2 + 0.025) and wy == pytest.approx(1.5 + 0.025)
    assert grid.world_to_cell(wx, wy) == (0, grid.height - 1)
    for x in range(grid.width):
        for y in range(grid.height):
            assert grid.world_to_cell(*grid.cell_to_world(x, y)) == (x, y)
    top_right = grid.cell_to_world(grid.width - 1, 0)
    assert top_right == pytest.approx((-3.2 + 5.5 * 0.05, 1.5 + 3.5 * 0.05))
    assert "origin_yaw" not in grid.meta


def test_ros_yaw_two_element_origin_and_absolute_image(tmp_path):
    path = write_ros(tmp_path, TRINARY, origin=[1, 2, 0.5])
    grid = load_ros_yaml(path)
    assert grid.origin == (1.0, 2.0) and grid.meta["origin_yaw"] == 0.5 and "note" in grid.meta
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "abs.yml").write_text(f"image: {tmp_path / 'map.png'}\nresolution: 0.1\norigin: [0, 0]\n")
    grid = load_map(sub / "abs.yml")
    assert grid.origin == (0.0, 0.0) and grid.blocked.shape == (2, 3)


BASE_YAML = {"image": "map.png", "resolution": 0.05, "origin": [0, 0, 0]}


@pytest.mark.parametrize("change, problem", [
    ({"image": None}, "missing required key 'image'"),
    ({"resolution": None}, "missing required key 'resolution'"),
    ({"origin": None}, "missing required key 'origin'"),
    ({"image": 3}, "image must be a file name"),
    ({"resolution": 0}, "resolution must be a positive number, got 0"),
    ({"resolution": -0.5}, "resolution must be a positive number"),
    ({"resolution": "fine"}, "resolution must be a positive number, got 'fine'"),
    ({"resolution": True}, "resolution must be a positive number"),
    ({"origin": [0]}, "origin must be a list"),
    ({"origin": [0, 0, 0, 0]}, "origin must be a list"),
    ({"origin": [0, "a", 0]}, "origin must be a list"),
    ({"origin": "0 0 0"}, "origin must be a list"),
    ({"occupied_thresh": 1.5}, "occupied_thresh must be a number in [0, 1], got 1.5"),
    ({"free_thresh": -0.1}, "free_thresh must be a number in [0, 1]"),
    ({"free_thresh": "low"}, "free_thresh must be a number in [0, 1]"),
    ({"free_thresh": 0.7}, "free_thresh (0.7) must be below occupied_thresh (0.65)"),
    ({"negate": 2}, "negate must be 0 or 1, got 2"),
    ({"negate": "yes"}, "negate must be 0 or 1"),
    ({"mode": "fancy"}, "mode must be one of trinary, scale, raw, got 'fancy'"),
    ({"image": "gone.png"}, "image file"),
])
def test_ros_bad_yaml_values(tmp_path, change, problem):
    Image.fromarray(np.zeros((2, 2), dtype=np.uint8)).save(tmp_path / "map.png")
    spec = {k: v for k, v in {**BASE_YAML, **change}.items() if v is not None}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(spec))
    expect_map_error(tmp_path / "bad.yaml", "bad.yaml", problem)


def test_ros_bad_files(tmp_path):
    expect_map_error(tmp_path / "none.yaml", "none.yaml", "file not found")
    write(tmp_path / "syntax.yaml", "image: map.png\nresolution: [0.05\norigin: [0, 0]\n")
    expect_map_error(tmp_path / "syntax.yaml", "syntax.yaml", "invalid YAML at line")
    for text, kind in [("- a\n- b\n", "list"), ("just words\n", "str"), ("", "NoneType")]:
        write(tmp_path / "shape.yaml", text)
        expect_map_error(tmp_path / "shape.yaml", "shape.yaml", "expected a YAML mapping", kind)
    write(tmp_path / "m.yaml", "image: gone.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
    expect_map_error(tmp_path / "m.yaml", "m.yaml", "gone.png", "not found")
    (tmp_path / "junk.png").write_bytes(b"this is not a png")
    write(tmp_path / "j.yaml", "image: junk.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
    expect_map_error(tmp_path / "j.yaml", "j.yaml", "junk.png", "cannot read image")


# ----------------------------------------------------------------- images and arrays


def test_png_threshold(tmp_path):
    Image.fromarray(np.array([[0, 127, 128, 255]], dtype=np.uint8)).save(tmp_path / "g.png")
    np.testing.assert_array_equal(load_map(tmp_path / "g.png").blocked, [[1, 1, 0, 0]])
    np.testing.assert_array_equal(load_image(tmp_path / "g.png", threshold=0.1).blocked, [[1, 0, 0, 0]])
    with pytest.raises(UserError):
        load_image(tmp_path / "g.png", threshold=1.5)


def test_pgm_ascii_and_binary(tmp_path):
    write(tmp_path / "a.pgm", "P2\n# comment\n3 2\n255\n0 255 10\n200 0 255\n")
    expected = [[1, 0, 1], [0, 1, 0]]
    np.testing.assert_array_equal(load_map(tmp_path / "a.pgm").blocked, expected)
    (tmp_path / "b.pgm").write_bytes(b"P5\n3 2\n255\n" + bytes([0, 255, 10, 200, 0, 255]))
    np.testing.assert_array_equal(load_map(tmp_path / "b.pgm").blocked, expected)


def test_png_transparent_pixels_are_unknown(tmp_path):
    rgba = np.full((1, 3, 4), 255, dtype=np.uint8)
    rgba[0, 1, 3] = 0
    rgba[0, 2, :3] = 0
    Image.fromarray(rgba, "RGBA").save(tmp_path / "t.png")
    np.testing.assert_array_equal(load_map(tmp_path / "t.png").blocked, [[0, 1, 1]])
    grid = load_map(tmp_path / "t.png", unknown_blocked=False)
    np.testing.assert_array_equal(grid.blocked, [[0, 0, 1]])
    assert grid.meta["unknown_cells"] == 1


def test_bad_images(tmp_path):
    expect_map_error(tmp_path / "none.png", "none.png", "not found")
    (tmp_path / "junk.pgm").write_bytes(b"P7 nonsense")
    expect_map_error(tmp_path / "junk.pgm", "junk.pgm", "cannot read image")


@pytest.mark.parametrize("array", [
    np.array([[True, False], [False, True]]),
    np.array([[1, 0], [0, 1]], dtype=np.int64),
    np.array([[1, 0], [0, 1]], dtype=np.uint8),
    np.array([[1.0, 0.0], [0.0, 1.0]]),
])
def test_npy_arrays(tmp_path, array):
    np.save(tmp_path / "a.npy", array)
    grid = load_map(tmp_path / "a.npy")
    np.testing.assert_array_equal(grid.blocked, [[1, 0], [0, 1]])
    assert grid.name == "a"


@pytest.mark.parametrize("array, problem", [
    (np.zeros((2, 2, 2), dtype=bool), "2-D array, got shape (2, 2, 2)"),
    (np.zeros(4, dtype=bool), "2-D array, got shape (4,)"),
    (np.zeros((0, 3), dtype=bool), "non-empty"),
    (np.array([[1, None]], dtype=object), "object arrays are not allowed"),
    (np.array([[0.0, np.nan]]), "NaN"),
    (np.array([[0, 2]]), "must be 0 (free) or 1 (blocked)"),
    (np.array([["a", "b"]]), "dtype <U1"),
])
def test_npy_bad_arrays(tmp_path, array, problem):
    np.save(tmp_path / "bad.npy", array, allow_pickle=True)
    expect_map_error(tmp_path / "bad.npy", "bad.npy", problem)


def test_npy_bad_files(tmp_path):
    expect_map_error(tmp_path / "none.npy", "none.npy", "file not found")
    (tmp_path / "text.npy").write_text("0 1\n1 0\n")
    expect_map_error(tmp_path / "text.npy", "text.npy", "not a .npy file", loader=load_npy)


def test_load_map_unsupported(tmp_path):
    expect_map_error(tmp_path / "map.txt", "map.txt", "unsupported map format '.txt'")
    expect_map_error(tmp_path / "map", "unsupported map format")


def test_movingai_world_frame(tmp_path):
    grid = load_map(write(tmp_path / "small.map", SMALL_MAP))
    assert grid.cell_to_world(0, 2) == (0.5, 0.5)  # bottom row is world y 0..1
    assert grid.cell_to_world(3, 0) == (3.5, 2.5)
    assert grid.world_to_cell(3.99, 2.99) == (3, 0)
    assert grid.world_to_cell(-0.01, 0.0) == (-1, 2)


# ----------------------------------------------------------------- padding


def brute_force_inflate(blocked: np.ndarray, radius: float, border: bool) -> np.ndarray:
    height, width = blocked.shape
    ys, xs = np.nonzero(blocked)
    out = np.zeros_like(blocked)
    for y in range(height):
        for x in range(width):
            near = np.any((xs - x) ** 2 + (ys - y) ** 2 <= radius ** 2 + 1e-9)
            edge = border and min(x + 1, y + 1, width - x, height - y) <= radius
            out[y, x] = blocked[y, x] or near or edge
    return out


@pytest.mark.parametrize("radius", [0, 1, 1.5, 2.5, math.sqrt(13)])
@pytest.mark.parametrize("border", [True, False])
def test_inflate_matches_brute_force(radius, border):
    rng = np.random.default_rng(7)
    grid = OccupancyGrid(rng.random((13, 17)) < 0.08, resolution=0.1, origin=(1.0, 2.0),
                         name="r", meta={"k": 1})
    padded = inflate(grid, radius, border_blocked=border)
    np.testing.assert_array_equal(padded.blocked, brute_force_inflate(grid.blocked, radius, border))
    assert (padded.resolution, padded.origin, padded.name) == (0.1, (1.0, 2.0), "r")
    assert padded.meta == {"k": 1, "padding_cells": radius}
    assert grid.meta == {"k": 1}


def test_inflate_single_cell_disk_shape():
    blocked = np.zeros((7, 7), dtype=bool)
    blocked[3, 3] = True
    padded = inflate(OccupancyGrid(blocked), 1.5, border_blocked=False).blocked
    expected = np.zeros((7, 7), dtype=bool)
    expected[2:5, 2:5] = True  # distances 1 and sqrt(2) <= 1.5 < 2
    np.testing.assert_array_equal(padded, expected)


def test_inflate_zero_is_a_copy_and_negative_rejected():
    grid = OccupancyGrid(np.eye(4, dtype=bool))
    padded = inflate(grid, 0)
    np.testing.assert_array_equal(padded.blocked, grid.blocked)
    assert padded.blocked is not grid.blocked
    with pytest.raises(UserError):
        inflate(grid, -1)


def test_inflate_border_only():
    padded = inflate(OccupancyGrid(np.zeros((6, 5), dtype=bool)), 1).blocked
    expected = np.ones((6, 5), dtype=bool)
    expected[1:-1, 1:-1] = False
    np.testing.assert_array_equal(padded, expected)


# -- ray casting ------------------------------------------------------------------------------

def test_raycast_finds_the_first_blocked_cell_and_the_map_edge():
    from harmonic_mpi.maps.raycast import Raycaster, cast
    blocked = np.zeros((10, 20), bool)          # 2 m x 1 m at 0.1 m per cell, origin (1, 2)
    blocked[:, 12] = True                       # a wall from x = 2.2 to 2.3
    blocked[0, 3] = True                        # one cell in the top row: x 1.3-1.4, y 2.9-3.0
    rc = Raycaster(blocked, 0.1, (1.0, 2.0))
    x0, y0 = 1.05, 2.55
    angles = np.array([0.0, math.pi, math.pi / 2, -math.pi / 2, math.atan2(0.4, 0.3)])
    d = rc.cast(x0, y0, angles, 5.0)
    tol = 0.1 / 2 ** 7 + 1e-12                  # six bisections of a half-cell interval
    # the wall, the west edge, the north edge, the south edge, the cell's bottom side
    want = np.array([1.15, 0.05, 0.45, 0.55, 0.4375])
    assert np.all(d - want <= tol) and np.all(d >= want - 1e-12)       # never short of a wall
    assert np.all(np.isinf(rc.cast(x0, y0, angles[:1], 1.0)))   # the wall is beyond max_range
    # the one-off function gives the very same numbers, and so does a grid's Raycaster
    assert np.array_equal(cast(blocked, 0.1, (1.0, 2.0), x0, y0, angles, 5.0), d)
    grid = OccupancyGrid(blocked, 0.1, (1.0, 2.0))
    assert np.array_equal(Raycaster.from_grid(grid).cast(x0, y0, angles, 5.0), d)
    # points are vectorised with the angles; outside the map counts as blocked
    many = rc.cast(np.array([1.05, 1.55]), np.array([2.55, 2.55]), np.zeros(2), 5.0)
    assert np.all(np.abs(many - [1.15, 0.65]) <= tol)
    assert rc.blocked_at(np.array([0.5, 1.05, 1.35, 2.25]), np.array([2.5, 2.5, 2.95, 2.5])).tolist() \
        == [True, False, True, True]
    # the cells a caster sees are the padded, bottom-up copy it documents
    assert rc.cells.shape == (12, 22) and rc.cells[1:-1, 1:-1][::-1].tolist() == blocked.tolist()


@pytest.mark.parametrize("blocked, resolution", [(np.zeros((0, 3), bool), 0.1),
                                                 (np.zeros(5, bool), 0.1),
                                                 (np.zeros((2, 2), bool), 0.0),
                                                 (np.zeros((2, 2), bool), math.nan)])
def test_raycast_refuses_an_empty_grid_or_a_bad_resolution(blocked, resolution):
    from harmonic_mpi.maps.raycast import Raycaster
    with pytest.raises(ValueError) as e:
        Raycaster(blocked, resolution)
    assert "\n" not in str(e.value)
