"""The global planner: room graphs from files and from maps, Dijkstra over doorways,
far goals projected onto the local window's border."""
import json
import math

import numpy as np
import pytest
import yaml

from harmonic_mpi.rooms import extract_graph, load_graph, project_goal
from harmonic_mpi.errors import MapError, UserError
from harmonic_mpi.maps import load_map
from harmonic_mpi.problem import Problem
from conftest import OFFICE


@pytest.fixture(scope="module")
def office():
    b = load_map(OFFICE).blocked
    return b, extract_graph(b)


def test_extracted_graph_labels_free_cells_and_finds_doorways(office):
    b, g = office
    assert (g.labels[b] == -1).all() and (g.labels[~b] >= 0).all()
    # the far corners of the office floor are different rooms, joined only through doors
    assert g.room_of(3, 3) != g.room_of(90, 60)
    for d in g.doors:
        assert all(not b[y, x] for x, y in d.cells)
        assert {int(g.labels[y, x]) for x, y in d.cells} == set(d.rooms)
    # the 3-cell doorway of the first room (row 27, columns 6..8) separates two regions
    assert g.labels[26, 7] != g.labels[28, 7]


def test_route_goes_door_to_door(office):
    b, g = office
    rooms, pts = g.route((3, 3), (90, 60))
    assert rooms[0] == g.room_of(3, 3) and rooms[-1] == g.room_of(90, 60)
    assert pts[0] == (3.0, 3.0) and pts[-1] == (90.0, 60.0)
    assert len(rooms) == len(pts) - 1 and len(set(rooms)) == len(rooms)
    length = sum(math.dist(p, q) for p, q in zip(pts, pts[1:]))
    assert length < 2.0 * (87 + 57)


def test_projection_onto_the_window_border(office):
    b, g = office
    window = (0, 0, 32, 32)
    assert project_goal(g, b, window, (3, 3), (20, 20)) == [(20, 20)]
    cells = project_goal(g, b, window, (3, 3), (90, 60))
    assert cells
    for x, y in cells:
        assert x in (0, 31) or y in (0, 31)
        assert not b[y, x]
    # a local field over the window with these goals is reachable from the start
    sub = b[0:32, 0:32]
    p = Problem.build(sub, cells)
    assert p.reachable(3, 3)


def _write(tmp_path, name, data, as_yaml):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if as_yaml else json.dumps(data))
    return path


@pytest.mark.parametrize("as_yaml", [True, False])
def test_graph_from_file(tmp_path, as_yaml):
    data = {"rooms": [{"id": 1, "name": "lab", "rects": [[0, 0, 5, 5]]},
                      {"id": 2, "name": "hall", "rects": [[6, 0, 20, 5]]},
                      {"id": 3, "name": "store", "cells": [[25, 2]]}],
            "doors": [{"between": [1, 2], "cells": [[5, 2]]}]}
    path = _write(tmp_path, "g.yaml" if as_yaml else "g.json", data, as_yaml)
    g = load_graph(path, (5, 30))
    assert g.names[1] == "lab" and g.room_of(3, 3) == 1 and g.room_of(10, 1) == 2
    rooms, pts = g.route((1, 1), (18, 4))
    assert rooms == [1, 2] and pts[1] == (5.0, 2.0)
    assert g.route((1, 1), (25, 2)) is None                    # no door to the store
    with pytest.raises(UserError, match=r"\(5, 0\) lies in no room"):
        g.room_of(5, 0)
    # round trip through the writer
    g.save(tmp_path / "copy.json")
    g2 = load_graph(tmp_path / "copy.json", (5, 30))
    assert np.array_equal(g2.labels, g.labels) and g2.doors[0].rooms == (1, 2)


@pytest.mark.parametrize("content, fragment", [
    (None, "cannot read"),
    ("rooms: [unclosed", "not valid yaml"),
    ("rooms:\n  - {id: 1, rects: [[0, 0, 50, 2]]}\n", "outside the 30x5 map"),
    ("rooms:\n  - {id: 1, cells: [[0, 0]]}\ndoors:\n  - {between: [1, 9], cells: [[0, 0]]}\n",
     "unknown rooms 1 and 9"),
    ("rooms:\n  - {name: nameless}\n", "malformed room graph"),
    ("[]\n", "malformed room graph"),
])
def test_bad_graph_files(tmp_path, content, fragment):
    path = tmp_path / "bad.yaml"
    if content is not None:
        path.write_text(content)
    with pytest.raises(MapError) as e:
        load_graph(path, (5, 30))
    msg = str(e.value)
    assert "bad.yaml" in msg and fragment in msg and "\n" not in msg


def test_unconnected_goal_projects_to_nothing():
    b = np.zeros((10, 30), dtype=bool)
    b[:, 15] = True
    g = extract_graph(b)
    assert g.route((2, 2), (25, 5)) is None
    assert project_goal(g, b, (0, 0, 10, 10), (2, 2), (25, 5)) == []
