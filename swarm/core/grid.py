"""A growable tiled grid: tiles allocated on first touch, a version counter per tile.

The map of a robot grows with what it sees and needs no world size. Cells are square,
`cell_size` metres; cell (ix, iy) covers [ix*c, (ix+1)*c) x [iy*c, (iy+1)*c) in the map
frame and may have negative indices. Cells are grouped into square tiles of `tile_cells`
cells; tile (tx, ty) holds cells ix // tile_cells == tx, iy // tile_cells == ty.

Storage is one dense numpy array covering the bounding box of the allocated tiles (so every
update is a single vectorised slice), plus per-tile arrays: `allocated` (touched at least
once) and `version` (bumped on every write, for deltas).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import cast

import numpy as np

from swarm.core import kernels


class TileGrid:
    """Sparse-by-tile 2D layer of one dtype, unknown cells holding `fill`."""

    __slots__ = ("cell_size", "tile_cells", "dtype", "fill", "data", "tx0", "ty0",
                 "allocated", "version", "pending", "epsilon")

    def __init__(self, cell_size: float, tile_cells: int, dtype: np.dtype | type, fill: float,
                 epsilon: float = 0.0):
        self.cell_size = float(cell_size)  # [m]
        self.tile_cells = int(tile_cells)
        self.dtype = np.dtype(dtype)
        self.fill = fill
        self.data = np.full((0, 0), fill, dtype=self.dtype)  # [iy, ix]
        self.tx0 = 0  # tile index of data's first tile column
        self.ty0 = 0  # tile index of data's first tile row
        self.allocated = np.zeros((0, 0), dtype=bool)  # [ty, tx]
        self.version = np.zeros((0, 0), dtype=np.int64)  # [ty, tx]
        # dead band of the versions: per tile, the summed largest cell change since the last
        # bump; a tile gets a new version (and so goes into the next delta) once this
        # reaches `epsilon`, which bounds how far a copy made from the deltas can lag
        self.epsilon = float(epsilon)
        self.pending = np.zeros((0, 0), dtype=np.float64)  # [ty, tx]

    # -- extent ---------------------------------------------------------------
    @property
    def tiles_shape(self) -> tuple[int, int]:
        """(rows, cols) of the allocated tile box."""
        return self.allocated.shape  # (rows, cols) of tiles

    @property
    def origin_cell(self) -> tuple[int, int]:
        """(ix, iy) of data[0, 0]."""
        return self.tx0 * self.tile_cells, self.ty0 * self.tile_cells

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices (ix, iy) of points (..., 2) in the map frame."""
        q = np.floor(np.asarray(xy, dtype=np.float64) / self.cell_size).astype(np.int64)
        return q[..., 0], q[..., 1]

    def ensure(self, ix0: int, iy0: int, ix1: int, iy1: int) -> None:
        """Grow storage to cover cells [ix0, ix1] x [iy0, iy1] (inclusive)."""
        tc = self.tile_cells
        tx0, ty0 = ix0 // tc, iy0 // tc
        tx1, ty1 = ix1 // tc, iy1 // tc
        rows, cols = self.allocated.shape
        if rows and cols:
            if tx0 >= self.tx0 and ty0 >= self.ty0 and tx1 < self.tx0 + cols and ty1 < self.ty0 + rows:
                return
            ntx0 = min(tx0, self.tx0)
            nty0 = min(ty0, self.ty0)
            ntx1 = max(tx1, self.tx0 + cols - 1)
            nty1 = max(ty1, self.ty0 + rows - 1)
            # grow by a margin so that a robot driving off the edge does not reallocate
            # every tick; the margin is part of storage, not allocated tiles
            margin = 2
            if ntx0 < self.tx0:
                ntx0 -= margin
            if nty0 < self.ty0:
                nty0 -= margin
            if ntx1 > self.tx0 + cols - 1:
                ntx1 += margin
            if nty1 > self.ty0 + rows - 1:
                nty1 += margin
        else:
            ntx0, nty0, ntx1, nty1 = tx0, ty0, tx1, ty1
        self._realloc(ntx0, nty0, nty1 - nty0 + 1, ntx1 - ntx0 + 1)

    def _realloc(self, ntx0: int, nty0: int, nrows: int, ncols: int) -> None:
        """Re-lay storage over tiles [ntx0, ntx0+ncols) x [nty0, nty0+nrows), keeping data."""
        tc = self.tile_cells
        rows, cols = self.allocated.shape
        data = np.full((nrows * tc, ncols * tc), self.fill, dtype=self.dtype)
        alloc = np.zeros((nrows, ncols), dtype=bool)
        ver = np.zeros((nrows, ncols), dtype=np.int64)
        pend = np.zeros((nrows, ncols), dtype=np.float64)
        if rows and cols:
            # overlap of old and new tile ranges (the new one contains the old when growing)
            ax0, ay0 = max(self.tx0, ntx0), max(self.ty0, nty0)
            ax1, ay1 = min(self.tx0 + cols, ntx0 + ncols), min(self.ty0 + rows, nty0 + nrows)
            if ax1 > ax0 and ay1 > ay0:
                so = (slice(ay0 - self.ty0, ay1 - self.ty0), slice(ax0 - self.tx0, ax1 - self.tx0))
                no = (slice(ay0 - nty0, ay1 - nty0), slice(ax0 - ntx0, ax1 - ntx0))
                data[no[0].start * tc:no[0].stop * tc, no[1].start * tc:no[1].stop * tc] = \
                    self.data[so[0].start * tc:so[0].stop * tc, so[1].start * tc:so[1].stop * tc]
                alloc[no] = self.allocated[so]
                ver[no] = self.version[so]
                pend[no] = self.pending[so]
        self.data, self.allocated, self.version, self.pending = data, alloc, ver, pend
        self.tx0, self.ty0 = ntx0, nty0

    def match_layout(self, other: TileGrid) -> None:
        """Give this grid exactly `other`'s storage layout (for aligned companion layers)."""
        shape = other.allocated.shape
        if (self.tx0, self.ty0) != (other.tx0, other.ty0) or self.allocated.shape != shape:
            self._realloc(other.tx0, other.ty0, shape[0], shape[1])

    def window(self, ix0: int, iy0: int, ix1: int, iy1: int) -> tuple[slice, slice, int, int]:
        """A tile-aligned window covering cells [ix0, ix1] x [iy0, iy1].

        Returns (row slice, column slice) into `data` plus the cell (ix, iy) of the
        window's first element. Storage is grown as needed.
        """
        self.ensure(ix0, iy0, ix1, iy1)
        tc = self.tile_cells
        wx0 = (ix0 // tc) * tc
        wy0 = (iy0 // tc) * tc
        wx1 = (ix1 // tc + 1) * tc
        wy1 = (iy1 // tc + 1) * tc
        ox, oy = self.origin_cell
        return slice(wy0 - oy, wy1 - oy), slice(wx0 - ox, wx1 - ox), wx0, wy0

    def touch(self, rows: slice, cols: slice, changed: np.ndarray) -> None:
        """Mark the tiles of a tile-aligned window where `changed` (bool) is set."""
        tc = self.tile_cells
        h, w = changed.shape
        # any() over two of four axes is an array; numpy's stub also allows a scalar
        blocks = cast(np.ndarray, changed.reshape(h // tc, tc, w // tc, tc).any(axis=(1, 3)))
        self.touch_blocks(rows, cols, blocks)

    def touch_blocks(self, rows: slice, cols: slice, blocks: np.ndarray) -> None:
        """`touch` given, per tile of the window, whether a cell changed (bool)."""
        tc = self.tile_cells
        tr = slice(rows.start // tc, rows.stop // tc)
        tcs = slice(cols.start // tc, cols.stop // tc)
        self.allocated[tr, tcs] |= blocks
        self.version[tr, tcs] += blocks
        self.pending[tr, tcs][blocks] = 0.0

    def note_change(self, rows: slice, cols: slice, delta: np.ndarray) -> None:
        """Record |change| per cell of a tile-aligned window; bump tiles past `epsilon`.

        A tile touched for the first time is always bumped (it becomes allocated)."""
        tc = self.tile_cells
        h, w = delta.shape
        self.note_blocks(rows, cols, delta.reshape(h // tc, tc, w // tc, tc).max(axis=(1, 3)))

    def note_blocks(self, rows: slice, cols: slice, blocks: np.ndarray) -> None:
        """`note_change` given, per tile of the window, its largest cell change."""
        tc = self.tile_cells
        # one compiled pass over the window's tiles, since this runs twice a tick (the
        # numpy form is in tests/reference_impl.py)
        kernels.note_blocks(self.pending, self.allocated.view(np.uint8), self.version,
                            np.asarray(blocks, dtype=np.float64), rows.start // tc,
                            cols.start // tc, self.epsilon)

    # -- cell access ----------------------------------------------------------
    def get(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """Values at cells (vectorised); `fill` outside storage."""
        ix = np.asarray(ix, dtype=np.int64)
        iy = np.asarray(iy, dtype=np.int64)
        ox, oy = self.origin_cell
        h, w = self.data.shape
        cx, cy = ix - ox, iy - oy
        inside = (cx >= 0) & (cy >= 0) & (cx < w) & (cy < h)
        out = np.full(ix.shape, self.fill, dtype=self.dtype)
        out[inside] = self.data[cy[inside], cx[inside]]
        return out

    def tile_slices(self, tx: int, ty: int) -> tuple[slice, slice]:
        """The (rows, cols) slices of `data` that hold tile (tx, ty)."""
        tc = self.tile_cells
        r = (ty - self.ty0) * tc
        c = (tx - self.tx0) * tc
        return slice(r, r + tc), slice(c, c + tc)

    def tile(self, tx: int, ty: int) -> np.ndarray:
        """A copy of one tile's cells [iy, ix]."""
        rs, cs = self.tile_slices(tx, ty)
        return self.data[rs, cs].copy()

    def set_tile(self, tx: int, ty: int, values: np.ndarray) -> None:
        """Overwrite tile (tx, ty) with `values`, growing the grid to hold it; the tile
        counts as allocated and changed."""
        tc = self.tile_cells
        self.ensure(tx * tc, ty * tc, tx * tc + tc - 1, ty * tc + tc - 1)
        rs, cs = self.tile_slices(tx, ty)
        self.data[rs, cs] = values
        self.allocated[ty - self.ty0, tx - self.tx0] = True
        self.version[ty - self.ty0, tx - self.tx0] += 1

    def tiles(self) -> Iterator[tuple[int, int, int]]:
        """(tx, ty, version) of every allocated tile, in row-major order."""
        rows, cols = np.nonzero(self.allocated)
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            yield c + self.tx0, r + self.ty0, int(self.version[r, c])

    def tile_count(self) -> int:
        """How many tiles are allocated."""
        return int(self.allocated.sum())

    # -- whole-layer views ----------------------------------------------------
    def bounds(self) -> tuple[int, int, int, int] | None:
        """(tx0, ty0, tx1, ty1) inclusive of the allocated tiles, or None."""
        rows, cols = np.nonzero(self.allocated)
        if rows.size == 0:
            return None
        return (int(cols.min()) + self.tx0, int(rows.min()) + self.ty0,
                int(cols.max()) + self.tx0, int(rows.max()) + self.ty0)

    def dense(self) -> tuple[np.ndarray, tuple[float, float]]:
        """A copy of the allocated bounding box [iy, ix] and its lower-left corner [m].

        Cells of unallocated tiles inside the box hold `fill`. An empty layer gives a
        (0, 0) array at (0, 0).
        """
        b = self.bounds()
        if b is None:
            return np.full((0, 0), self.fill, dtype=self.dtype), (0.0, 0.0)
        tx0, ty0, tx1, ty1 = b
        tc = self.tile_cells
        rs = slice((ty0 - self.ty0) * tc, (ty1 - self.ty0 + 1) * tc)
        cs = slice((tx0 - self.tx0) * tc, (tx1 - self.tx0 + 1) * tc)
        arr = self.data[rs, cs].copy()
        alloc = np.repeat(np.repeat(self.allocated[rs.start // tc:rs.stop // tc,
                                                   cs.start // tc:cs.stop // tc], tc, 0), tc, 1)
        arr[~alloc] = self.fill
        return arr, (tx0 * tc * self.cell_size, ty0 * tc * self.cell_size)

    def copy(self) -> TileGrid:
        """An independent copy: data, tile box, versions and pending changes."""
        g = TileGrid(self.cell_size, self.tile_cells, self.dtype, self.fill)
        g.data = self.data.copy()
        g.tx0, g.ty0 = self.tx0, self.ty0
        g.allocated = self.allocated.copy()
        g.version = self.version.copy()
        g.pending = self.pending.copy()
        g.epsilon = self.epsilon
        return g
