# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
# cython: initializedcheck=False
"""Compiled inner loops of the per-tick work: the scan's inverse sensor model, the
pheromone deposit, a peer layer's resampling and fusion (the merge of Algorithm 1),
pheromone reads and the laser's ray cast.

Each kernel is a plain loop over cells, beams or walls that does in one pass what the
vectorised numpy form does through many whole-window temporaries. They compute the
same expressions in the same order in IEEE double (float32 where the map is float32; no
fast-math), so they agree with the numpy forms (kept in `tests/reference_impl.py`) cell for
cell; the one difference allowed is the last bit of `exp` and `log`, which the C library
computes here and numpy's SIMD code there. Same build, same inputs: same bits, in every process.

Built by `pip install` (Cython, see setup.py) and imported through `swarm.core.kernels`;
importing it costs nothing at run time.
"""

import numpy as np

from libc.math cimport copysign, cos, exp, fabs, floor, isnan, log, pow, rint, sin, sqrt, INFINITY


cdef inline double _tau(double raw, long lag, const double* table, Py_ssize_t ntab,
                        double keep, double tau0) noexcept nogil:
    """A stored pheromone value evaporated by `lag` ticks (NaN, never touched: tau0).
    (A raw pointer: passing a memoryview to a function costs a reference count.)"""
    if isnan(raw):
        return tau0
    if lag < 0:
        lag = 0
    if lag < ntab:
        return raw * table[lag]
    return raw * pow(keep, <double>lag)


def scan_update(float[:, :] win, double ox, double oy, const double[:] cos,
                const double[:] sin, const double[:] steps, const double[:] rc, hit,
                float l_free, float l_occ, float l_max, long tc):
    """Inverse sensor model on a tile-aligned window (in place); returns per tile of the
    window the largest |change| of a cell (float32).

    Every cell sampled along a beam (steps u < rc, in cells, from (ox, oy)) is free once,
    except the cells of the hits (beams with `hit`), which are occupied once."""
    cdef Py_ssize_t h = win.shape[0], w = win.shape[1]
    cdef Py_ssize_t nb = cos.shape[0], ns = steps.shape[0]
    mark_arr = np.zeros(h * w, dtype=np.uint8)
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.float32)
    hit_arr = np.ascontiguousarray(hit, dtype=np.uint8)
    cdef unsigned char[:] mark = mark_arr
    cdef const unsigned char[:] hits = hit_arr
    cdef float[:, :] blocks = blocks_arr
    cdef Py_ssize_t b, k, i, j, row
    cdef double cb, sb, r, u
    cdef unsigned char m
    cdef float old, new, d, lo = -l_max
    with nogil:
        for b in range(nb):
            cb = cos[b]
            sb = sin[b]
            r = rc[b]
            for k in range(ns):
                u = steps[k]
                if not u < r:
                    break
                mark[<Py_ssize_t>(oy + sb * u) * w + <Py_ssize_t>(ox + cb * u)] = 1
        for b in range(nb):
            if hits[b]:
                r = rc[b]
                mark[<Py_ssize_t>floor(oy + r * sin[b]) * w
                     + <Py_ssize_t>floor(ox + r * cos[b])] = 2
        for i in range(h):
            row = i * w
            for j in range(w):
                m = mark[row + j]
                if m == 0:
                    continue
                old = win[i, j]
                if m == 1:
                    new = old + l_free
                    if new < lo:
                        new = lo
                else:
                    new = old + l_occ
                    if new > l_max:
                        new = l_max
                win[i, j] = new
                d = fabs(new - old)
                if d > blocks[i // tc, j // tc]:
                    blocks[i // tc, j // tc] = d
    return blocks_arr


cdef double HALF_PI = 1.5707963267948966


cdef inline Py_ssize_t _nearest_beam(double left, double ahead, const double* bound_tan,
                                     Py_ssize_t nbound, double a0, double inv_da) noexcept nogil:
    """The beam nearest the bearing atan2(left, ahead), ahead > 0 (see `deposit`); `inv_da`:
    1 / the step between beams (the guess it makes needs no division: the search after it
    makes any guess exact)."""
    cdef double z, az, guess
    cdef Py_ssize_t k
    z = left / ahead
    az = fabs(z)
    if az <= 1.0:
        guess = 0.7853981633974483 * z - z * (az - 1.0) * (0.2447 + 0.0663 * az)
    else:
        z = 1.0 / z
        az = fabs(z)
        guess = 0.7853981633974483 * z - z * (az - 1.0) * (0.2447 + 0.0663 * az)
        guess = (HALF_PI if left > 0.0 else -HALF_PI) - guess
    k = <Py_ssize_t>rint((guess - a0) * inv_da)
    if k < 0:
        k = 0
    elif k > nbound:
        k = nbound
    return _search_beam(left, ahead, bound_tan, nbound, k)


cdef inline Py_ssize_t _search_beam(double left, double ahead, const double* bound_tan,
                                    Py_ssize_t nbound, Py_ssize_t k) noexcept nogil:
    """From any beam k in [0, nbound], the beam nearest atan2(left, ahead), ahead > 0: the
    one with exactly as many boundaries below the bearing as its index."""
    while k > 0 and not left > ahead * bound_tan[k - 1]:  # bearing not above boundary k-1
        k -= 1
    while k < nbound and left > ahead * bound_tan[k]:
        k += 1
    return k


def deposit(double[:, :] vals, int[:, :] stamp, const long long[:] di,
            const long long[:] dj, const double[:] offx, const double[:] offy, double sx,
            double sy, double hc, double hs, double rd, long qx0, long qy0,
            const double[:] ranges, const double[:] bound_tan, double a0, double da,
            long t, const double[:] table,
            double tau0, double keep, double strength, double sigma2, const long long[:] hx,
            const long long[:] hy, double obstacle_tau, long tc):
    """Equations 3-6 over the cells of the front half-disc of radius rd that the laser
    sees, then `obstacle_tau` at the laser hits, on a window of the pheromone layer (in
    place); returns per tile of the window the largest |change| of a cell (float32).

    The disc: cells (di, dj) from the robot's cell, centres (offx, offy) from that cell's
    corner, which is (sx, sy) from the robot [m]; (hc, hs) the heading's cos and sin; the
    robot's cell is window cell (qx0, qy0). A cell is seen when it is no farther than the
    range of the beam nearest its bearing, rint((bearing - a0) / da) clipped to the beams
    (a0: first beam's angle, da: the step), found without an atan2 per cell: a guess from a
    cheap arctangent (error under 0.1 deg, below half a beam), then moved until exactly as
    many of the angles half-way between beams lie below the bearing as its index says.
    `bound_tan`: those angles' tangents, -inf at or below -90 deg, +inf at or above 90.
    (hx, hy): window cells of the hits (outside ones skipped)."""
    cdef Py_ssize_t h = vals.shape[0], w = vals.shape[1]
    cdef Py_ssize_t n, nd = di.shape[0], nh = hx.shape[0], k
    cdef Py_ssize_t nbound = bound_tan.shape[0]
    # a tile's figure is the largest last change of its cells: a cell that a laser hit
    # overwrites counts with the hit's change only, so the hit cells are marked first
    hit_arr = np.zeros((h, w), dtype=np.uint8)
    before_arr = np.empty(nh, dtype=np.float64)
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.float32)
    tile_arr = np.empty(h + w, dtype=np.intp)  # tile row of each row, then column of each column
    cdef float[:, :] blocks = blocks_arr
    cdef unsigned char[:, :] is_hit = hit_arr
    cdef Py_ssize_t[:] tile_of = tile_arr
    cdef double[:] before = before_arr
    cdef Py_ssize_t beam = 0, last = -2, x, y  # last: the disc cell whose beam was found last
    cdef double dx, dy, ahead, left, d2, r, old, new, bearing, rd2 = rd * rd
    cdef double inv_da = 1.0 / da
    cdef float d
    with nogil:
        for k in range(h):
            tile_of[k] = k // tc
        for k in range(w):
            tile_of[h + k] = k // tc
        for n in range(nh):
            x = hx[n]
            y = hy[n]
            if 0 <= x < w and 0 <= y < h:
                is_hit[y, x] = 1
        for n in range(nd):
            dx = offx[n] + sx
            dy = offy[n] + sy
            ahead = dx * hc + dy * hs
            if not ahead >= 0.0:
                continue
            d2 = dx * dx + dy * dy
            if not d2 <= rd2:
                continue
            left = dy * hc - dx * hs
            if ahead > 0.0:
                if last == n - 1:  # the disc's next cell along a row: the bearing moved a little
                    beam = _search_beam(left, ahead, &bound_tan[0], nbound, beam)
                else:
                    beam = _nearest_beam(left, ahead, &bound_tan[0], nbound, a0, inv_da)
                last = n
            else:  # on the side line: atan2 is exactly +-90 deg (0 at the robot itself)
                bearing = 0.0 if left == 0.0 else (HALF_PI if left > 0.0 else -HALF_PI)
                beam = <Py_ssize_t>rint((bearing - a0) / da)
                if beam < 0:
                    beam = 0
                elif beam > nbound:
                    beam = nbound
            r = ranges[beam]
            if not d2 <= r * r:
                continue
            y = dj[n] + qy0
            x = di[n] + qx0
            old = _tau(vals[y, x], (t - 1) - stamp[y, x], &table[0], table.shape[0], keep, tau0)
            new = old * keep + (1.0 - old) * (strength * exp(-d2 / sigma2))
            vals[y, x] = new
            stamp[y, x] = t
            if not is_hit[y, x]:
                d = <float>fabs(new - old)
                if d > blocks[tile_of[y], tile_of[h + x]]:
                    blocks[tile_of[y], tile_of[h + x]] = d
        # the hits read the values left by the deposit, all before any is written (a cell
        # hit by two beams changes once)
        for n in range(nh):
            x = hx[n]
            y = hy[n]
            if 0 <= x < w and 0 <= y < h:
                before[n] = _tau(vals[y, x], t - stamp[y, x], &table[0], table.shape[0], keep, tau0)
        for n in range(nh):
            x = hx[n]
            y = hy[n]
            if 0 <= x < w and 0 <= y < h:
                vals[y, x] = obstacle_tau
                stamp[y, x] = t
                d = <float>fabs(obstacle_tau - before[n])
                if d > blocks[tile_of[y], tile_of[h + x]]:
                    blocks[tile_of[y], tile_of[h + x]] = d
    return blocks_arr


def warp_index(double tx, double ty, double ci, double si, double c, long wx0, long wy0,
               long wh, long ww, long px0, long py0, long pw, long ph):
    """For each cell of a window (wh x ww cells from cell (wx0, wy0)) of this robot's grid,
    the flat index into the peer's layer (ph x pw cells from peer cell (px0, py0)) of the
    cell its centre maps to under the inverse transform (tx, ty, cos, sin); -1 outside."""
    out_arr = np.empty((wh, ww), dtype=np.int64)
    cdef long long[:, :] out = out_arr
    cdef Py_ssize_t i, j
    cdef long jx, jy
    cdef double cx, cy, px, py
    with nogil:
        for i in range(wh):
            cy = (wy0 + i + 0.5) * c
            for j in range(ww):
                cx = (wx0 + j + 0.5) * c
                px = tx + ci * cx - si * cy
                py = ty + si * cx + ci * cy
                jx = <long>floor(px / c) - px0
                jy = <long>floor(py / c) - py0
                if 0 <= jx < pw and 0 <= jy < ph:
                    out[i, j] = jy * pw + jx
                else:
                    out[i, j] = -1
    return out_arr


cdef inline bint _peer_cell(double tx, double ty, double ci, double si, double c, long x,
                            long y, long px0, long py0, long pw, long ph, long* jx,
                            long* jy) noexcept nogil:
    """The peer cell that the centre of this robot's cell (x, y) maps to under the inverse
    transform (tx, ty, cos, sin); False when it is outside the peer's layer. The same
    arithmetic as `warp_index`."""
    cdef double cx = (x + 0.5) * c, cy = (y + 0.5) * c
    cdef double px = tx + ci * cx - si * cy
    cdef double py = ty + si * cx + ci * cy
    jx[0] = <long>floor(px / c) - px0
    jy[0] = <long>floor(py / c) - py0
    return 0 <= jx[0] < pw and 0 <= jy[0] < ph


cdef inline void _narrow(double a, double b, double lo, double hi, double* j0,
                         double* j1) noexcept nogil:
    """Narrow [j0, j1] to the j with lo <= a + b * j <= hi."""
    if b > 1e-12:
        j0[0] = max(j0[0], (lo - a) / b)
        j1[0] = min(j1[0], (hi - a) / b)
    elif b < -1e-12:
        j0[0] = max(j0[0], (hi - a) / b)
        j1[0] = min(j1[0], (lo - a) / b)
    elif a < lo or a > hi:
        j0[0] = 1.0
        j1[0] = 0.0


cdef inline void _row_span(double tx, double ty, double ci, double si, double c, long wx0,
                           long y, long px0, long py0, long pw, long ph, long w,
                           long* start, long* stop) noexcept nogil:
    """The columns [start, stop) of a window row (cell row y, w cells from cell wx0) whose
    centres can map into the peer's layer: the rest of the row is outside it for sure. The
    span is padded by two cells each way, so rounding never leaves out a cell that
    `_peer_cell` would take; every cell in it is still checked by `_peer_cell`."""
    cdef double cy = (y + 0.5) * c, x0 = (wx0 + 0.5) * c
    cdef double j0 = 0.0, j1 = <double>w
    _narrow(tx + ci * x0 - si * cy, ci * c, (px0 - 2) * c, (px0 + pw + 2) * c, &j0, &j1)
    _narrow(ty + si * x0 + ci * cy, si * c, (py0 - 2) * c, (py0 + ph + 2) * c, &j0, &j1)
    if j1 < j0:
        start[0] = 0
        stop[0] = 0
        return
    start[0] = max(<long>floor(j0) - 2, 0)
    stop[0] = min(<long>floor(j1) + 3, w)


cdef inline float _fuse_occupancy(float mine, float theirs, double sig_theirs, bint have_sig,
                                  bint rule_max, double l_max, double known_eps,
                                  double* last) noexcept nogil:
    """`fuse_occupancy`'s rule on one known peer cell: the larger magnitude (`rule_max`), or
    the mean of the two probabilities as log-odds (never exactly 0: `known_eps` keeps the
    cell known), within +-l_max. `sig_theirs` is the peer value's sigmoid where `have_sig`
    (a table of it per code), else taken here. `last` holds the last pair averaged and its
    result: neighbouring cells often hold the same pair (saturated free space, walls), and
    the same pair gives the same bits, so the two exp and the log are taken once per run."""
    cdef double m64 = mine, t64 = theirs, p, out
    if rule_max:
        out = t64 if fabs(t64) > fabs(m64) else m64
    elif m64 == 0:
        out = t64
    elif m64 == last[0] and t64 == last[1]:
        out = last[2]
    else:
        if not have_sig:
            sig_theirs = 1.0 / (1.0 + exp(-t64))
        p = 0.5 * (1.0 / (1.0 + exp(-m64)) + sig_theirs)
        if p < 1e-12:
            p = 1e-12
        elif p > 1 - 1e-12:
            p = 1 - 1e-12
        out = log(p / (1.0 - p))
        if out == 0.0:
            out = copysign(known_eps, m64)
        last[0] = m64
        last[1] = t64
        last[2] = out
    if out < -l_max:
        out = -l_max
    elif out > l_max:
        out = l_max
    return <float>out


cdef inline bint _fuse_pheromone(double cur, double theirs, int rule, double* fused,
                                 double* d) noexcept nogil:
    """`merge_pheromone`'s rule on one known peer cell: its tau where this robot knows none
    (`d` inf), else the mean (`rule` 0) or the larger (1); False for this robot's own (2)."""
    if isnan(cur):
        fused[0] = theirs
        d[0] = INFINITY
    elif rule == 2:
        return False
    elif rule == 1:
        fused[0] = cur if cur >= theirs else theirs
        d[0] = fused[0] - cur
    else:
        fused[0] = 0.5 * (cur + theirs)
        d[0] = fabs(fused[0] - cur)
    return True


def merge_occupancy(float[:, :] view, const float[:, :] peer, double tx, double ty,
                    double ci, double si, double c, long wx0, long wy0, long px0, long py0,
                    bint rule_max, double l_max, double known_eps, long tc):
    """Fuse a peer's occupancy (log-odds, 0 unknown; ph x pw cells from peer cell (px0,
    py0)) into a tile-aligned window of this robot's layer (from cell (wx0, wy0)), in place:
    nearest cell under the inverse transform, then `fuse_occupancy`'s rule per cell.
    Returns per tile of the window the largest |change| (float32) and the cells changed."""
    cdef Py_ssize_t h = view.shape[0], w = view.shape[1], i, j
    cdef long ph = peer.shape[0], pw = peer.shape[1], jx = 0, jy = 0, changed = 0, j0 = 0, j1 = 0
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.float32)
    cdef float[:, :] blocks = blocks_arr
    cdef float theirs, mine, fused, d
    # the last pair of values (mine, theirs) fused and its result (`_fuse_occupancy`)
    cdef double last[3]
    last[0] = last[1] = last[2] = 0.0
    with nogil:
        for i in range(h):
            _row_span(tx, ty, ci, si, c, wx0, wy0 + i, px0, py0, pw, ph, w, &j0, &j1)
            for j in range(j0, j1):
                if not _peer_cell(tx, ty, ci, si, c, wx0 + j, wy0 + i, px0, py0, pw, ph,
                                  &jx, &jy):
                    continue
                theirs = peer[jy, jx]
                if theirs == 0:
                    continue
                mine = view[i, j]
                fused = _fuse_occupancy(mine, theirs, 0.0, False, rule_max, l_max, known_eps,
                                        last)
                d = fabs(fused - mine)
                view[i, j] = fused
                if d != 0:
                    changed += 1
                    if d > blocks[i // tc, j // tc]:
                        blocks[i // tc, j // tc] = d
    return blocks_arr, changed


def merge_pheromone(double[:, :] vals, const double[:, :] peer, double tx, double ty,
                    double ci, double si, double c, long wx0, long wy0, long px0, long py0,
                    long tc, int rule=0):
    """Fuse a peer's pheromone (tau at this robot's map time, NaN unknown) into a
    materialised, tile-aligned window of this robot's layer, in place: where both are
    known, the mean of the two (`rule` 0), the larger (1) or this robot's (2); the peer's
    where only it is. Returns per tile the largest |change| (float64; inf where a cell
    became known) and the cells changed."""
    cdef Py_ssize_t h = vals.shape[0], w = vals.shape[1], i, j
    cdef long ph = peer.shape[0], pw = peer.shape[1], jx = 0, jy = 0, changed = 0, j0 = 0, j1 = 0
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.float64)
    cdef double[:, :] blocks = blocks_arr
    cdef double theirs, cur, fused, d
    with nogil:
        for i in range(h):
            _row_span(tx, ty, ci, si, c, wx0, wy0 + i, px0, py0, pw, ph, w, &j0, &j1)
            for j in range(j0, j1):
                if not _peer_cell(tx, ty, ci, si, c, wx0 + j, wy0 + i, px0, py0, pw, ph,
                                  &jx, &jy):
                    continue
                theirs = peer[jy, jx]
                if isnan(theirs):
                    continue
                cur = vals[i, j]
                if not _fuse_pheromone(cur, theirs, rule, &fused, &d):
                    continue
                vals[i, j] = fused
                if d != 0:
                    changed += 1
                    if d > blocks[i // tc, j // tc]:
                        blocks[i // tc, j // tc] = d
    return blocks_arr, changed


def merge_trace(unsigned char[:, :] view, const unsigned char[:, :] peer, double tx,
                double ty, double ci, double si, double c, long wx0, long wy0, long px0,
                long py0, long tc):
    """Mark as visited every cell of a tile-aligned window whose peer cell is visited;
    returns per tile whether a cell changed (bool) and the cells changed."""
    cdef Py_ssize_t h = view.shape[0], w = view.shape[1], i, j
    cdef long ph = peer.shape[0], pw = peer.shape[1], jx = 0, jy = 0, changed = 0, j0 = 0, j1 = 0
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.bool_)
    cdef unsigned char[:, :] blocks = blocks_arr.view(np.uint8)
    with nogil:
        for i in range(h):
            _row_span(tx, ty, ci, si, c, wx0, wy0 + i, px0, py0, pw, ph, w, &j0, &j1)
            for j in range(j0, j1):
                if view[i, j] != 0:
                    continue
                if not _peer_cell(tx, ty, ci, si, c, wx0 + j, wy0 + i, px0, py0, pw, ph,
                                  &jx, &jy):
                    continue
                if peer[jy, jx] != 0:
                    view[i, j] = 1
                    changed += 1
                    blocks[i // tc, j // tc] = 1
    return blocks_arr, changed


cdef inline long _ifloor(double v) noexcept nogil:
    """floor(v) as an integer, exact for any finite v within a long's range (a cast and a
    compare: libm's floor is a call where the target has no SSE4.1)."""
    cdef long r = <long>v
    return r - 1 if v < r else r


cdef inline int _peer_code(const unsigned char* codes, const int* index, long tw, long tc,
                           const int* tile_of, const int* cell_of, double tx, double ty,
                           double ci, double si, double c, long x, long y, long px0,
                           long py0, long pw, long ph) noexcept nogil:
    """The code of the peer cell that the centre of this robot's cell (x, y) maps to (the
    arithmetic of `_peer_cell`), or -1 outside the peer's tile box or in a tile it did not
    send. `codes` (n, tc, tc) and `index` (rows, tw) are C-contiguous; `tile_of` and
    `cell_of` split a peer cell offset into its tile and its place in it (tables: an
    integer division per cell costs more than the rest of the lookup). Raw pointers: a
    memoryview passed to a function costs a reference count."""
    cdef double cx = (x + 0.5) * c, cy = (y + 0.5) * c
    cdef double px = tx + ci * cx - si * cy
    cdef double py = ty + si * cx + ci * cy
    cdef long jx = _ifloor(px / c) - px0, jy = _ifloor(py / c) - py0
    cdef long k
    if not (0 <= jx < pw and 0 <= jy < ph):
        return -1
    k = index[tile_of[jy] * tw + tile_of[jx]]
    if k < 0:
        return -1
    return codes[(k * tc + cell_of[jy]) * tc + cell_of[jx]]


cdef _splits(long n, long tc):
    """(tile, place in tile) of offsets 0 .. n-1, as int32 arrays (see `_peer_code`)."""
    cdef long i
    tile_arr = np.empty(n + 1, dtype=np.int32)
    cell_arr = np.empty(n + 1, dtype=np.int32)
    cdef int[::1] tile = tile_arr, cell = cell_arr
    for i in range(n + 1):
        tile[i] = i // tc
        cell[i] = i % tc
    return tile_arr, cell_arr


def merge_occupancy_codes(float[:, :] view, const unsigned char[:, :, ::1] codes,
                          const int[:, ::1] index, const float[::1] lut, double tx, double ty,
                          double ci, double si, double c, long wx0, long wy0, long px0,
                          long py0, bint rule_max, double l_max, double known_eps, long tc):
    """`merge_occupancy` of a peer layer given as quantised tiles: `codes` (n, tc, tc) the
    tiles' codes, `index` per tile of the peer's tile box (its first cell (px0, py0)) the
    tile's place in `codes` (-1: not sent, unknown), `lut` each code's log-odds. The same
    cells, values and arithmetic as `merge_occupancy` on the assembled layer (the peer's
    sigmoid is taken once per code)."""
    cdef Py_ssize_t h = view.shape[0], w = view.shape[1], i, j
    cdef long ph = index.shape[0] * tc, pw = index.shape[1] * tc
    cdef long changed = 0, j0 = 0, j1 = 0, bi
    cdef int q
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.float32)
    cdef float[:, :] blocks = blocks_arr
    cdef float theirs, mine, fused, d
    cdef double sig[256]
    for q in range(256):
        sig[q] = 1.0 / (1.0 + exp(-<double>lut[q]))
    tile_arr, cell_arr = _splits(max(pw, ph, h, w), tc)
    cdef int[::1] tile_of = tile_arr, cell_of = cell_arr
    cdef const unsigned char* cp = &codes[0, 0, 0]
    cdef const int* ip = &index[0, 0]
    cdef long tw = index.shape[1]
    # the last pair fused, as in `merge_occupancy`
    cdef double last[3]
    last[0] = last[1] = last[2] = 0.0
    with nogil:
        for i in range(h):
            _row_span(tx, ty, ci, si, c, wx0, wy0 + i, px0, py0, pw, ph, w, &j0, &j1)
            bi = tile_of[i]
            for j in range(j0, j1):
                q = _peer_code(cp, ip, tw, tc, &tile_of[0], &cell_of[0], tx, ty, ci, si, c,
                               wx0 + j, wy0 + i, px0, py0, pw, ph)
                if q < 0:
                    continue
                theirs = lut[q]
                if theirs == 0:
                    continue
                mine = view[i, j]
                fused = _fuse_occupancy(mine, theirs, sig[q], True, rule_max, l_max, known_eps,
                                        last)
                d = fabs(fused - mine)
                view[i, j] = fused
                if d != 0:
                    changed += 1
                    if d > blocks[bi, tile_of[j]]:
                        blocks[bi, tile_of[j]] = d
    return blocks_arr, changed


def merge_pheromone_codes(double[:, :] vals, const unsigned char[:, :, ::1] codes,
                          const int[:, ::1] index, const double[::1] lut, double tx, double ty,
                          double ci, double si, double c, long wx0, long wy0, long px0,
                          long py0, long tc, int rule=0):
    """`merge_pheromone` of a peer layer given as quantised tiles (see
    `merge_occupancy_codes`; `lut`: each code's tau, NaN for unknown)."""
    cdef Py_ssize_t h = vals.shape[0], w = vals.shape[1], i, j
    cdef long ph = index.shape[0] * tc, pw = index.shape[1] * tc
    cdef long changed = 0, j0 = 0, j1 = 0, bi
    cdef int q
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.float64)
    cdef double[:, :] blocks = blocks_arr
    cdef double theirs, cur, fused, d
    tile_arr, cell_arr = _splits(max(pw, ph, h, w), tc)
    cdef int[::1] tile_of = tile_arr, cell_of = cell_arr
    cdef const unsigned char* cp = &codes[0, 0, 0]
    cdef const int* ip = &index[0, 0]
    cdef long tw = index.shape[1]
    with nogil:
        for i in range(h):
            _row_span(tx, ty, ci, si, c, wx0, wy0 + i, px0, py0, pw, ph, w, &j0, &j1)
            bi = tile_of[i]
            for j in range(j0, j1):
                q = _peer_code(cp, ip, tw, tc, &tile_of[0], &cell_of[0], tx, ty, ci, si, c,
                               wx0 + j, wy0 + i, px0, py0, pw, ph)
                if q < 0:
                    continue
                theirs = lut[q]
                if isnan(theirs):
                    continue
                cur = vals[i, j]
                if not _fuse_pheromone(cur, theirs, rule, &fused, &d):
                    continue
                vals[i, j] = fused
                if d != 0:
                    changed += 1
                    if d > blocks[bi, tile_of[j]]:
                        blocks[bi, tile_of[j]] = d
    return blocks_arr, changed


def merge_trace_codes(unsigned char[:, :] view, const unsigned char[:, :, ::1] codes,
                      const int[:, ::1] index, double tx, double ty, double ci, double si,
                      double c, long wx0, long wy0, long px0, long py0, long tc):
    """`merge_trace` of a peer layer given as tiles (see `merge_occupancy_codes`)."""
    cdef Py_ssize_t h = view.shape[0], w = view.shape[1], i, j
    cdef long ph = index.shape[0] * tc, pw = index.shape[1] * tc
    cdef long changed = 0, j0 = 0, j1 = 0, bi
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.bool_)
    cdef unsigned char[:, :] blocks = blocks_arr.view(np.uint8)
    tile_arr, cell_arr = _splits(max(pw, ph, h, w), tc)
    cdef int[::1] tile_of = tile_arr, cell_of = cell_arr
    cdef const unsigned char* cp = &codes[0, 0, 0]
    cdef const int* ip = &index[0, 0]
    cdef long tw = index.shape[1]
    with nogil:
        for i in range(h):
            _row_span(tx, ty, ci, si, c, wx0, wy0 + i, px0, py0, pw, ph, w, &j0, &j1)
            bi = tile_of[i]
            for j in range(j0, j1):
                if view[i, j] != 0:
                    continue
                if _peer_code(cp, ip, tw, tc, &tile_of[0], &cell_of[0], tx, ty, ci, si, c,
                              wx0 + j, wy0 + i, px0, py0, pw, ph) > 0:
                    view[i, j] = 1
                    changed += 1
                    blocks[bi, tile_of[j]] = 1
    return blocks_arr, changed


def materialize(double[:, :] vals, int[:, :] stamp, long t, const double[:] table):
    """Bring a window's stored pheromone to tick t in place (vals *= (1 - rho) ** lag,
    stamps to t), as `PheromoneMap.materialize` does; False, with nothing changed, when
    a lag is past the table (the caller then takes the numpy form)."""
    cdef Py_ssize_t h = vals.shape[0], w = vals.shape[1], i, j, ntab = table.shape[0]
    cdef long long lag
    cdef bint any_lag = False, past = False
    with nogil:
        for i in range(h):
            for j in range(w):
                lag = t - stamp[i, j]
                if lag >= ntab:
                    past = True
                    break
                if lag != 0:
                    any_lag = True
            if past:
                break
        if any_lag and not past:
            for i in range(h):
                for j in range(w):
                    lag = t - stamp[i, j]
                    if lag < 0:
                        lag = 0
                    vals[i, j] = vals[i, j] * table[lag]
                    stamp[i, j] = t
    return not past


def pheromone_at(const double[:, :] vals, const int[:, :] stamp, long ox, long oy,
                 const long long[:] ix, const long long[:] iy, long t, const double[:] table,
                 double keep, double tau0):
    """tau at cells (ix, iy) at tick t: unknown or outside storage reads tau0."""
    cdef Py_ssize_t h = vals.shape[0], w = vals.shape[1], n = ix.shape[0], k
    cdef long cx, cy
    out_arr = np.empty(n, dtype=np.float64)
    cdef double[:] out = out_arr
    with nogil:
        for k in range(n):
            cx = ix[k] - ox
            cy = iy[k] - oy
            if 0 <= cx < w and 0 <= cy < h:
                out[k] = _tau(vals[cy, cx], t - stamp[cy, cx], &table[0], table.shape[0], keep, tau0)
            else:
                out[k] = tau0
    return out_arr


def sample_intervals(const double[:, :] vals, const int[:, :] stamp, long ox, long oy,
                     double c, double x, double y, double theta, const double[:, :] ang,
                     const long long[:, :] beam, const double[:] ranges, double laser_range,
                     double sense_radius, long t, const double[:] table, double keep,
                     double tau0):
    """Mean tau of each interval (IAS-SS step 1): row s of `ang` (body-frame angles [rad])
    holds the interval's K arc points, each read at R_D or at the laser hit along beam
    `beam[s, k]` when that is nearer; unknown cells read tau0. The same arithmetic as
    `ias.sample_points` + `PheromoneMap.sample` + the mean over K."""
    cdef Py_ssize_t ns = ang.shape[0], nk = ang.shape[1], h = vals.shape[0]
    cdef Py_ssize_t w = vals.shape[1], si, k
    cdef long cx, cy
    cdef double r, dist, wa, px, py, acc, tau
    out_arr = np.empty(ns, dtype=np.float64)
    cdef double[:] out = out_arr
    with nogil:
        for si in range(ns):
            acc = 0.0
            for k in range(nk):
                r = ranges[beam[si, k]]
                if isnan(r):
                    r = laser_range
                if r < 0.0:
                    r = 0.0
                elif r > laser_range:
                    r = laser_range
                dist = r if r < sense_radius else sense_radius
                wa = theta + ang[si, k]
                px = x + dist * cos(wa)
                py = y + dist * sin(wa)
                cx = <long>floor(px / c) - ox
                cy = <long>floor(py / c) - oy
                if 0 <= cx < w and 0 <= cy < h:
                    tau = _tau(vals[cy, cx], t - stamp[cy, cx], &table[0], table.shape[0],
                               keep, tau0)
                else:
                    tau = tau0
                acc = acc + tau
            out[si] = acc / nk
    return out_arr


def ray_cast(const double[:, :] walls, const double[:] px, const double[:] py,
             const double[:] dx, const double[:] dy, double max_range,
             const double[:, :] circles, double u_eps, double colinear):
    """Distance along each ray (origin px, py; unit direction dx, dy) to the first wall
    segment or disc it meets, else max_range; see `swarm.core.world.ray_cast`."""
    cdef Py_ssize_t n = px.shape[0], i, m, k
    best_arr = np.empty(n, dtype=np.float64)
    cdef double[:] best = best_arr
    cdef double b, ax, ay, ex, ey, wx, wy, den, u_num, tt, u, dist, ta, tb, lo, hi
    cdef double fx, fy, bb, cc, disc
    with nogil:
        for i in range(n):
            b = max_range
            for m in range(walls.shape[0]):
                ax = walls[m, 0]
                ay = walls[m, 1]
                ex = walls[m, 2] - ax
                ey = walls[m, 3] - ay
                wx = ax - px[i]
                wy = ay - py[i]
                den = dx[i] * ey - dy[i] * ex
                u_num = wx * dy[i] - wy * dx[i]
                tt = (wx * ey - wy * ex) / den
                u = u_num / den
                if tt >= 0.0 and u >= -u_eps and u <= 1.0 + u_eps:
                    dist = tt
                else:
                    dist = INFINITY
                if fabs(u_num) <= colinear and fabs(u_num - den) <= colinear:
                    ta = wx * dx[i] + wy * dy[i]
                    tb = ta + (ex * dx[i] + ey * dy[i])
                    lo = ta if ta < tb else tb
                    hi = tb if ta < tb else ta
                    if hi >= 0.0:
                        dist = lo if lo > 0.0 else 0.0
                if dist < b:
                    b = dist
            for k in range(circles.shape[0]):
                fx = px[i] - circles[k, 0]
                fy = py[i] - circles[k, 1]
                bb = fx * dx[i] + fy * dy[i]
                cc = fx * fx + fy * fy - circles[k, 2] * circles[k, 2]
                disc = bb * bb - cc
                if cc > 0.0 and disc >= 0.0:
                    tt = -bb - sqrt(disc)
                    if tt >= 0.0 and tt < b:
                        b = tt
            best[i] = b
    return best_arr


def note_blocks(double[:, :] pending, unsigned char[:, :] allocated, long long[:, :] version,
                const double[:, :] blocks, Py_ssize_t r0, Py_ssize_t c0, double epsilon):
    """`TileGrid.note_blocks` on tiles [r0, r0 + rows) x [c0, c0 + cols) of a layer: per
    tile, add the window's largest cell change to `pending`; a changed tile whose pending
    change reached `epsilon`, or that was never allocated, gets a new version (and is
    allocated, its pending change reset). The numpy form is in tests/reference_impl.py."""
    cdef Py_ssize_t rows = blocks.shape[0], cols = blocks.shape[1], i, j
    cdef double p, b
    # bounds are not checked inside the loop (boundscheck=False): check the window once
    if r0 < 0 or c0 < 0 or r0 + rows > pending.shape[0] or c0 + cols > pending.shape[1] \
            or allocated.shape[0] != pending.shape[0] or allocated.shape[1] != pending.shape[1] \
            or version.shape[0] != pending.shape[0] or version.shape[1] != pending.shape[1]:
        raise ValueError(f"tiles [{r0}, {r0 + rows}) x [{c0}, {c0 + cols}) are outside the "
                         f"layer's {pending.shape[0]} x {pending.shape[1]} tiles")
    with nogil:
        for i in range(rows):
            for j in range(cols):
                b = blocks[i, j]
                p = pending[r0 + i, c0 + j] + b
                if b > 0 and (p >= epsilon or not allocated[r0 + i, c0 + j]):
                    pending[r0 + i, c0 + j] = 0.0
                    allocated[r0 + i, c0 + j] = 1
                    version[r0 + i, c0 + j] += 1
                else:
                    pending[r0 + i, c0 + j] = p


def broadcast_items(list groups, list items, object robot, dict sizes, tuple kinds,
                    long max_tiles, long max_index):
    """The items of a broadcast `[groups, items]` meant for `robot`, as `[layer, tx, ty,
    kind, cells]` (each `item[1:]`), when every recipient list and every item looks as
    `tiles.decode_broadcast_list` requires and no tile repeats; None otherwise, for the
    checks in Python to name what is wrong (this is their fast path, not a second rule)."""
    cdef Py_ssize_t r, i, n = len(items)
    cdef list mine = [], group, item, body = []
    cdef set seen = set()
    cdef object size, tx, ty, key
    if len(groups) > max_tiles or n > max_tiles:
        return None
    for r in range(len(groups)):
        if type(groups[r]) is not list:
            return None
        group = groups[r]
        for i in range(len(group)):
            if type(group[i]) is not int:
                return None
        mine.append(robot in group)
    for i in range(n):
        if type(items[i]) is not list:
            return None
        item = items[i]
        if len(item) == 0 or type(item[0]) is not int or not 0 <= item[0] < len(groups):
            return None
        if not mine[item[0]]:
            continue
        if len(item) != 6 or type(item[1]) is not str or type(item[5]) is not bytes:
            return None
        size = sizes.get(item[1])
        tx, ty = item[2], item[3]
        if (size is None or len(<bytes>item[5]) != size or type(tx) is not int
                or type(ty) is not int or not -max_index <= tx <= max_index
                or not -max_index <= ty <= max_index or type(item[4]) is not int
                or item[4] not in kinds):
            return None
        key = (item[1], tx, ty)
        if key in seen:
            return None
        seen.add(key)
        body.append(item[1:])
    if len(body) > max_tiles:
        return None
    return body
