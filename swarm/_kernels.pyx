# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
# cython: initializedcheck=False
"""Compiled inner loops of the per-tick work: the scan's inverse sensor model, the
pheromone deposit, a peer layer's resampling, pheromone reads and the laser's ray cast.

Each kernel is a plain loop over cells, beams or walls that does in one pass what the
vectorised numpy form did in twenty temporaries over 26,000-cell windows. They compute the
same expressions in the same order in IEEE double (float32 where the map is float32; no
fast-math), so they agree with the numpy forms (kept in `tests/reference_impl.py`) cell for
cell; the one difference allowed is the last bit of `exp`, which the C library computes
here and numpy's SIMD code there. Same build, same inputs: same bits, in every process.

Built by `pip install` (Cython, see setup.py) and imported through `swarm.kernels`;
importing it costs nothing at run time.
"""

import numpy as np

from libc.math cimport exp, fabs, floor, isnan, pow, rint, sqrt, INFINITY, NAN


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


def front_disc(const double[:] offx, const double[:] offy, double sx, double sy, double hc,
               double hs, double rd):
    """The disc cells in the front half-disc of radius rd: their indices into the disc,
    and per cell the body-frame (left, ahead) offsets [m] and squared distance [m^2].

    (offx, offy): the disc cells' centres from the robot's cell corner, (sx, sy) that
    corner from the robot [m], (hc, hs) the heading's cos and sin."""
    cdef Py_ssize_t n = offx.shape[0], k, m = 0
    sel_arr = np.empty(n, dtype=np.int64)
    left_arr = np.empty(n, dtype=np.float64)
    fwd_arr = np.empty(n, dtype=np.float64)
    d2_arr = np.empty(n, dtype=np.float64)
    cdef long long[:] sel = sel_arr
    cdef double[:] left = left_arr, fwd = fwd_arr, dist2 = d2_arr
    cdef double dx, dy, ahead, d2, rd2 = rd * rd
    with nogil:
        for k in range(n):
            dx = offx[k] + sx
            dy = offy[k] + sy
            ahead = dx * hc + dy * hs
            d2 = dx * dx + dy * dy
            if ahead >= 0.0 and d2 <= rd2:
                sel[m] = k
                left[m] = dy * hc - dx * hs
                fwd[m] = ahead
                dist2[m] = d2
                m += 1
    return sel_arr[:m], left_arr[:m], fwd_arr[:m], d2_arr[:m]


def deposit(double[:, :] vals, long long[:, :] stamp, const long long[:] qx,
            const long long[:] qy, const double[:] bearing, const double[:] d2s,
            const double[:] ranges, double a0, double da, long t, const double[:] table,
            double tau0, double keep, double strength, double sigma2, const long long[:] hx,
            const long long[:] hy, double obstacle_tau, long tc):
    """Equations 3-6 over the cells of the front half-disc that the laser sees, then
    `obstacle_tau` at the laser hits, on a window of the pheromone layer (in place);
    returns per tile of the window the largest |change| of a cell (float32).

    (qx, qy): window cells of the front half-disc, with their body-frame bearing [rad] and
    squared distance [m^2]; a cell is seen when it is no farther than the range of the
    beam nearest its bearing. (hx, hy): window cells of the hits (outside ones skipped)."""
    cdef Py_ssize_t h = vals.shape[0], w = vals.shape[1]
    cdef Py_ssize_t n, nq = qx.shape[0], nh = hx.shape[0], nt = 0, k, nbeam = ranges.shape[0]
    change_arr = np.zeros((h, w), dtype=np.float32)
    touched_arr = np.empty(nq + nh, dtype=np.int64)  # flat cells written
    before_arr = np.empty(nh, dtype=np.float64)
    blocks_arr = np.zeros((h // tc, w // tc), dtype=np.float32)
    cdef float[:, :] change = change_arr, blocks = blocks_arr
    cdef long long[:] touched = touched_arr
    cdef double[:] before = before_arr
    cdef Py_ssize_t beam, x, y
    cdef double d2, r, old, new
    cdef float d
    with nogil:
        for n in range(nq):
            d2 = d2s[n]
            beam = <Py_ssize_t>rint((bearing[n] - a0) / da)
            if beam < 0:
                beam = 0
            elif beam > nbeam - 1:
                beam = nbeam - 1
            r = ranges[beam]
            if not d2 <= r * r:
                continue
            y = qy[n]
            x = qx[n]
            old = _tau(vals[y, x], (t - 1) - stamp[y, x], &table[0], table.shape[0], keep, tau0)
            new = old * keep + (1.0 - old) * (strength * exp(-d2 / sigma2))
            vals[y, x] = new
            stamp[y, x] = t
            change[y, x] = <float>fabs(new - old)
            touched[nt] = y * w + x
            nt += 1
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
                change[y, x] = <float>fabs(obstacle_tau - before[n])
                touched[nt] = y * w + x
                nt += 1
        for k in range(nt):
            y = touched[k] // w
            x = touched[k] - y * w
            d = change[y, x]
            if d > blocks[y // tc, x // tc]:
                blocks[y // tc, x // tc] = d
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


def pheromone_at(const double[:, :] vals, const long long[:, :] stamp, long ox, long oy,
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


def ray_cast(const double[:, :] walls, const double[:] px, const double[:] py,
             const double[:] dx, const double[:] dy, double max_range,
             const double[:, :] circles, double u_eps, double colinear):
    """Distance along each ray (origin px, py; unit direction dx, dy) to the first wall
    segment or disc it meets, else max_range; see `swarm.world.ray_cast`."""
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
