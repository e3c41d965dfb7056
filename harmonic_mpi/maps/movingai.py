"""Moving AI benchmark maps (``.map``): read and write.

Format: header lines ``type octile``, ``height H``, ``width W`` (in any order; the
``type`` line is often missing), a line ``map``, then H rows of W characters.
``.`` ``G`` ``S`` are passable, ``@`` ``O`` ``T`` ``W`` blocked.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from harmonic_mpi.errors import MapError
from harmonic_mpi.maps.grid import OccupancyGrid

PASSABLE = ".GS"
BLOCKED = "@OTW"


def load_movingai(path) -> OccupancyGrid:
    """Read a Moving AI ``.map`` file; resolution 1 m, origin (0, 0)."""
    path = Path(path)
    lines = _read_lines(path)
    header, first_row = _parse_header(path, lines)
    height = _positive_int(path, header, "height")
    width = _positive_int(path, header, "width")
    rows = _take_rows(path, lines[first_row:], first_row, height, width)
    return OccupancyGrid(_rows_to_blocked(path, rows), resolution=1.0, origin=(0.0, 0.0),
                         name=path.stem, meta={"format": "movingai", "type": header.get("type")})


def save_movingai(grid: OccupancyGrid, path) -> None:
    """Write ``grid`` as an octile Moving AI map ('.' free, '@' blocked)."""
    rows = ["".join("@" if b else "." for b in row) for row in grid.blocked]
    text = f"type octile\nheight {grid.height}\nwidth {grid.width}\nmap\n" + "\n".join(rows) + "\n"
    Path(path).write_text(text, encoding="ascii")


def _read_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise MapError(f"{path}: file not found") from None
    except UnicodeDecodeError:
        raise MapError(f"{path}: not a text file") from None
    except OSError as e:
        raise MapError(f"{path}: cannot read file: {e.strerror or e}") from None
    # Trailing whitespace and CR (CRLF files) carry no meaning in any line.
    return [line.rstrip() for line in text.split("\n")]


def _parse_header(path: Path, lines: list[str]) -> tuple[dict[str, str], int]:
    """Header keywords up to the ``map`` line, and the index of the first row."""
    header = {}
    for i, line in enumerate(lines):
        words = line.split(maxsplit=1)
        if not words:
            continue
        key = words[0].lower()
        if key == "map" and len(words) == 1:
            return header, i + 1
        header[key] = words[1] if len(words) > 1 else ""
    raise MapError(f"{path}: no 'map' line ending the header")


def _positive_int(path: Path, header: dict[str, str], key: str) -> int:
    if key not in header:
        raise MapError(f"{path}: header has no '{key}' line")
    try:
        value = int(header[key])
    except ValueError:
        value = 0
    if value <= 0:
        raise MapError(f"{path}: {key} must be a positive integer, got {header[key]!r}")
    return value


def _take_rows(path: Path, lines: list[str], first_line: int, height: int, width: int) -> list[str]:
    """Exactly ``height`` rows of ``width`` characters; trailing blank lines are ignored."""
    while lines and not lines[-1]:
        lines = lines[:-1]
    if len(lines) < height:
        raise MapError(f"{path}: only {len(lines)} map rows, header says height {height}")
    if len(lines) > height:
        raise MapError(f"{path}: {len(lines)} map rows, header says height {height}")
    for r, row in enumerate(lines):
        if len(row) != width:
            raise MapError(f"{path}: row {r} (line {first_line + r + 1}) has {len(row)} "
                           f"characters, header says width {width}")
    return lines


def _rows_to_blocked(path: Path, rows: list[str]) -> np.ndarray:
    codes = np.frombuffer("".join(rows).encode("utf-32-le"), dtype=np.uint32)
    codes = codes.reshape(len(rows), len(rows[0]))
    blocked = np.isin(codes, [ord(c) for c in BLOCKED])
    bad = ~blocked & ~np.isin(codes, [ord(c) for c in PASSABLE])
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise MapError(f"{path}: row {r}, column {c}: unknown map character {chr(codes[r, c])!r}")
    return blocked
