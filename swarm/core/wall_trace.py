"""Wall segments from a raster: the outlines of solid cells, traced and simplified.

Each 4-connected region of solid cells is outlined along the cell edges that face a
non-solid cell (or the raster's border), counter-clockwise with the solid on the left.
Where two regions touch only at a corner the trace turns towards the solid it follows,
so each region keeps an outline of its own. Runs of collinear edges become one segment,
then each closed outline is simplified (Douglas-Peucker) within a tolerance, which turns
the staircase of a slanted wall into a straight segment.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["outlines", "simplify_loop", "trace_walls"]

# (dx, dy) unit steps, counter-clockwise: +x, +y, -x, -y
_DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))


def outlines(solid: np.ndarray) -> list[list[tuple[int, int]]]:
    """Closed outlines of the solid cells of `solid` ([row, col], row 0 at the bottom), as
    lists of grid corners (x = col, y = row), collinear corners dropped; the first corner
    is not repeated at the end."""
    s = np.asarray(solid, dtype=bool)
    if s.ndim != 2:
        raise ValueError(f"a raster is 2-D, got shape {s.shape}")
    p = np.pad(s, 1)
    core = p[1:-1, 1:-1]
    out: dict[tuple[int, int], list[int]] = {}
    # a solid cell's side that faces a non-solid one is an edge, directed with the solid on
    # its left: below -> +x, right -> +y, above -> -x, left -> -y
    faces = ((p[:-2, 1:-1], 0, (0, 0)), (p[1:-1, 2:], 1, (1, 0)),
             (p[2:, 1:-1], 2, (1, 1)), (p[1:-1, :-2], 3, (0, 1)))
    for neighbour, d, (ox, oy) in faces:
        rows, cols = np.nonzero(core & ~neighbour)
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            out.setdefault((c + ox, r + oy), []).append(d)
    loops: list[list[tuple[int, int]]] = []
    for start in sorted(out):
        while out.get(start):
            loops.append(_walk(out, start))
    return loops


def _walk(out: dict[tuple[int, int], list[int]], start: tuple[int, int]
          ) -> list[tuple[int, int]]:
    """Follow unused edges from `start` until back there, preferring left turns."""
    d = out[start].pop(0)
    corners = [start]
    x, y = start
    while True:
        x, y = x + _DIRS[d][0], y + _DIRS[d][1]
        if (x, y) == start:
            break
        # every corner has as many edges in as out, so one is left here
        options = out[(x, y)]
        nd = next((d + turn) % 4 for turn in (1, 0, 3) if (d + turn) % 4 in options)
        options.remove(nd)
        if nd != d:
            corners.append((x, y))
        d = nd
    # the start may sit in the middle of a straight run
    if len(corners) > 2 and _collinear(corners[-1], corners[0], corners[1]):
        corners.pop(0)
    return corners


def _collinear(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> bool:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) == 0


def _dp(pts: np.ndarray, tol: float) -> list[int]:
    """Indices kept by Douglas-Peucker on an open polyline (both ends kept)."""
    keep = [0, len(pts) - 1]
    stack = [(0, len(pts) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        a, b = pts[i], pts[j]
        ab = b - a
        seg = pts[i + 1:j] - a
        n = math.hypot(ab[0], ab[1])
        if n == 0:
            dist = np.hypot(seg[:, 0], seg[:, 1])
        else:
            dist = np.abs(ab[0] * seg[:, 1] - ab[1] * seg[:, 0]) / n
        k = int(np.argmax(dist))
        if dist[k] > tol:
            m = i + 1 + k
            keep.append(m)
            stack += [(i, m), (m, j)]
    return sorted(keep)


def simplify_loop(corners: list[tuple[float, float]], tol: float) -> list[tuple[float, float]]:
    """A closed polyline simplified within `tol`: cut at the corner farthest from the first,
    each half simplified alone; at least the two cut corners are kept."""
    if len(corners) < 4 or tol <= 0:
        return list(corners)
    pts = np.asarray(corners, dtype=np.float64)
    far = int(np.argmax(np.hypot(*(pts - pts[0]).T)))
    first = pts[:far + 1]
    second = np.concatenate([pts[far:], pts[:1]])
    a = _dp(first, tol)
    b = [far + i for i in _dp(second, tol)][1:-1]
    return [corners[i % len(corners)] for i in a + b]


def trace_walls(solid: np.ndarray, cell: float, tolerance: float) -> np.ndarray:
    """Wall segments (n, 4) x0, y0, x1, y1 [m] outlining the solid cells of a raster whose
    lower-left corner is (0, 0) and whose cells are `cell` m wide, simplified within
    `tolerance` m. Segments on the raster's own border are left out: a world's boundary is
    implied."""
    s = np.asarray(solid, dtype=bool)
    rows, cols = s.shape
    segs: list[tuple[float, float, float, float]] = []
    for loop in outlines(s):
        pts = simplify_loop([(float(x), float(y)) for x, y in loop], tolerance / cell)
        pairs = zip(pts, pts[1:] + pts[:1], strict=True) if len(pts) > 2 else [(pts[0], pts[1])]
        for (x0, y0), (x1, y1) in pairs:
            if (x0, y0) == (x1, y1):
                continue
            on_border = ((x0 == x1 and x0 in (0, cols)) or (y0 == y1 and y0 in (0, rows)))
            if not on_border:
                segs.append((x0 * cell, y0 * cell, x1 * cell, y1 * cell))
    return np.array(segs, dtype=np.float64).reshape(-1, 4)
