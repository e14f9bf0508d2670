"""The emulated lidars' hot loops compiled with numba: ray casts and the beam-noise mixture.

An emulated LDS-01 writes 300 packets a second, six readings each; numpy spends most of a
packet's time in call overhead on six-element arrays (a profile of ``tb3-bridge sim --robots
2`` put 89 % of a robot's CPU in the emulated lidar, docs/fleet.md). These kernels do the same
arithmetic one reading at a time in registers:

* :func:`sensor_rays` — each reading's ray from where the sensor was at its time (the robot's
  arcs, firmware_sim/robot.py);
* :func:`cast_geometry` — rays against line segments, solid discs and walking discs (the
  geometry world, firmware_sim/world.py);
* :func:`cast_boxes` — rays against the other robots' oriented footprint boxes
  (firmware_sim/fleet_world.py);
* :func:`cast_grid` — rays through an occupancy grid to the first occupied cell (Amanatides &
  Woo's traversal, firmware_sim/grid_world.py);
* :func:`mixture` and :func:`lds01_readings` — the beam model's four error types applied to
  true ranges with random numbers drawn beforehand (firmware_sim/lidar_noise.py).

This is the emulator's own ray caster, written apart from the estimator's
(estimator/raycast/) on purpose: the emulated lidar is the truth the estimator is tested
against, so the two must not share a bug. The numpy versions these kernels replaced stay in
world.py and fleet_world.py as references: tests/test_world.py and tests/test_fleet_sim.py
compare the three (loop, numpy, compiled), benchmarks/bench_fleet_lidar.py times old and new.

The kernels compile on first use and are cached beside this file (numba's ``cache=True``);
:func:`warm_up` compiles or loads them before a lidar starts streaming, so the first packet
is not late.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

__all__ = [
    "HIT",
    "MAX",
    "RAND",
    "SHORT",
    "SEGMENT_EPS",
    "cast_boxes",
    "cast_geometry",
    "cast_grid",
    "f64_vector",
    "lds01_readings",
    "mixture",
    "sensor_rays",
    "warm_up",
]

HIT, SHORT, MAX, RAND = 0, 1, 2, 3  # mixture component of each reading (lidar_noise.py)
# segments are closed and a hair longer: a ray through a shared vertex cannot slip between two
SEGMENT_EPS = 1e-9

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


def f64_vector(a: Any) -> np.ndarray:
    """``a`` as a 1-D C-contiguous writeable float64 array, the one layout the kernels are
    compiled for (``a`` itself when it is one already)."""
    if (
        type(a) is np.ndarray
        and a.ndim == 1
        and a.dtype == np.float64
        and a.flags.c_contiguous
        and a.flags.writeable
    ):
        return a
    return np.array(a, dtype=np.float64).reshape(-1)


@_jit
def sensor_rays(
    arcs: Any, times: Any, offset_x: float, local_angles: Any, local_x: Any, local_y: Any,
    ox: Any, oy: Any, angles: Any,
) -> None:  # fmt: skip
    """World-frame rays of a sensor at ``offset_x`` ahead of base_footprint, reading i at
    times[i]: the robot's pose then from ``arcs`` (SimRobot.arcs_between, integrate_arc's
    formulas), the ray from the sensor's origin (plus local_x, local_y in the sensor frame when
    given) at local_angles[i] in the sensor frame."""
    for i in range(times.shape[0]):
        t = times[i]
        k = 0
        while k + 1 < arcs.shape[0] and arcs[k + 1, 0] <= t:
            k += 1
        dt = max(0.0, t - arcs[k, 0])
        x, y, th, v, w = arcs[k, 1], arcs[k, 2], arcs[k, 3], arcs[k, 4], arcs[k, 5]
        if abs(w) < 1e-9:
            x, y = x + v * dt * math.cos(th), y + v * dt * math.sin(th)
        else:
            th2 = th + w * dt
            r = v / w
            x = x + r * (math.sin(th2) - math.sin(th))
            y = y - r * (math.cos(th2) - math.cos(th))
            th = th2 - 2.0 * math.pi * math.floor((th2 + math.pi) / (2.0 * math.pi))
        c, s = math.cos(th), math.sin(th)
        x, y = x + offset_x * c, y + offset_x * s
        if local_x.shape[0]:
            x, y = x + c * local_x[i] - s * local_y[i], y + s * local_x[i] + c * local_y[i]
        ox[i], oy[i], angles[i] = x, y, th + local_angles[i]


@_jit
def _segments_hit(ox: float, oy: float, dx: float, dy: float, seg: Any, best: float) -> float:
    """Nearest t ≥ 0 where the ray o + t·d meets a segment a + s·e, 0 ≤ s ≤ 1 (rows ax ay ex ey)."""
    for j in range(seg.shape[0]):
        ex, ey = seg[j, 2], seg[j, 3]
        denom = dx * ey - dy * ex  # d × e; 0: parallel (a collinear graze is not a hit)
        if denom == 0.0:
            continue
        wx, wy = seg[j, 0] - ox, seg[j, 1] - oy
        t = (wx * ey - wy * ex) / denom  # (w × e) / (d × e)
        s = (wx * dy - wy * dx) / denom  # (w × d) / (d × e)
        if t >= 0.0 and -SEGMENT_EPS <= s <= 1.0 + SEGMENT_EPS and t < best:
            best = t
    return best


@_jit
def _disc_hit(ox: float, oy: float, dx: float, dy: float, cx: float, cy: float, r: float) -> float:
    """Smallest t ≥ 0 on the rim of the disc (cx, cy, r) along a unit ray, else inf (from
    inside the disc, the far rim)."""
    px, py = cx - ox, cy - oy
    b = px * dx + py * dy
    disc = b * b - (px * px + py * py - r * r)
    if disc < 0.0:
        return math.inf
    root = math.sqrt(disc)
    if b - root >= 0.0:
        return b - root
    if b + root >= 0.0:
        return b + root
    return math.inf


@_jit
def _walker_at(m: Any, t: float) -> tuple[float, float]:
    """Centre of a walking disc at time t; row m: start x y, end − start x y, r, speed, phase,
    length (a triangle wave along the segment, firmware_sim/world.py MovingObstacle)."""
    length = m[7]
    if length == 0.0:
        return m[0], m[1]
    s = (t * m[5] + m[6]) % (2.0 * length)
    frac = (s if s <= length else 2.0 * length - s) / length
    return m[0] + frac * m[2], m[1] + frac * m[3]


@_jit
def cast_geometry(
    ox: Any, oy: Any, angles: Any, times: Any, seg: Any, circ: Any, walkers: Any,
    max_range: float, out: Any,
) -> None:  # fmt: skip
    """out[i]: distance along ray i to the first segment, disc or walking disc (at times[i];
    none when ``times`` is empty), inf beyond max_range."""
    moving = times.shape[0] > 0
    for i in range(ox.shape[0]):
        x, y = ox[i], oy[i]
        dx, dy = math.cos(angles[i]), math.sin(angles[i])
        best = _segments_hit(x, y, dx, dy, seg, math.inf)
        for j in range(circ.shape[0]):
            best = min(best, _disc_hit(x, y, dx, dy, circ[j, 0], circ[j, 1], circ[j, 2]))
        if moving:
            for j in range(walkers.shape[0]):
                cx, cy = _walker_at(walkers[j], times[i])
                best = min(best, _disc_hit(x, y, dx, dy, cx, cy, walkers[j, 4]))
        out[i] = best if best <= max_range else math.inf


@_jit
def _slab(p: float, d: float, h: float) -> tuple[float, float, bool]:
    """Entry and exit t of a ray (origin p, direction d along one box axis) through the slab
    |x| ≤ h; False when it never is inside (parallel outside, or exactly along its face)."""
    if d == 0.0:
        return -math.inf, math.inf, -h < p < h
    a, b = (-h - p) / d, (h - p) / d
    return min(a, b), max(a, b), True


@_jit
def cast_boxes(
    ox: Any, oy: Any, angles: Any, times: Any, slot_s: float, first: int, boxes: Any,
    slot: Any, others: Any, hx: Any, hy: Any, max_range: float, out: Any,
) -> None:  # fmt: skip
    """out[i] = min(out[i], distance to the nearest box of ``others``), boxes within max_range.

    boxes (K, M, 4): box j's centre x, y and heading cos, sin in row k of the table; ray i
    meets the boxes of row slot[i], or with ``slot`` empty of row (⌊times[i] / slot_s⌋ − first)
    mod K (a table of K slots from first on, or a ring of the last K slots with first = 0).
    hx, hy (M,): half sizes. A ray starting inside a box sees its far side.
    """
    dense = slot.shape[0] == 0
    for i in range(ox.shape[0]):
        dx, dy = math.cos(angles[i]), math.sin(angles[i])
        best = out[i]
        k = (math.floor(times[i] / slot_s) - first) % boxes.shape[0] if dense else slot[i]
        for j in others:
            c, s = boxes[k, j, 2], boxes[k, j, 3]
            wx, wy = ox[i] - boxes[k, j, 0], oy[i] - boxes[k, j, 1]
            lo_x, hi_x, in_x = _slab(c * wx + s * wy, c * dx + s * dy, hx[j])
            lo_y, hi_y, in_y = _slab(c * wy - s * wx, c * dy - s * dx, hy[j])
            if not (in_x and in_y):
                continue
            near, far = max(lo_x, lo_y), min(hi_x, hi_y)
            if far < max(near, 0.0):
                continue
            dist = near if near >= 0.0 else far
            if dist < best and dist <= max_range:
                best = dist
        out[i] = best


@_jit
def cast_grid(occ: Any, gx: Any, gy: Any, angles: Any, max_cells: float, out: Any) -> None:
    """out[i]: distance in cells along ray i (from gx, gy in cell units) to the first occupied
    cell it is in or enters, inf when none lies within max_cells (a ray from outside the grid
    may enter it; one that leaves it sees nothing more)."""
    h, w = occ.shape
    for i in range(gx.shape[0]):
        dx, dy = math.cos(angles[i]), math.sin(angles[i])
        col, row = math.floor(gx[i]), math.floor(gy[i])
        step_c = 1 if dx >= 0 else -1
        step_r = 1 if dy >= 0 else -1
        inv_x = 1.0 / abs(dx)  # inf along an axis: that kind of line is never crossed
        inv_y = 1.0 / abs(dy)
        next_x = ((col + 1 - gx[i]) if dx >= 0 else (gx[i] - col)) * inv_x
        next_y = ((row + 1 - gy[i]) if dy >= 0 else (gy[i] - row)) * inv_y
        if math.isnan(next_x):
            next_x = math.inf
        if math.isnan(next_y):
            next_y = math.inf
        dist, found, entered = 0.0, math.inf, False
        while dist <= max_cells:
            if 0 <= col < w and 0 <= row < h:
                if occ[int(row), int(col)]:
                    found = dist
                    break
                entered = True
            elif entered:  # left the grid: a ray cannot come back into a rectangle
                break
            if next_x <= next_y:  # a tie crosses the vertical line first
                dist, col, next_x = next_x, col + step_c, next_x + inv_x
            else:
                dist, row, next_y = next_y, row + step_r, next_y + inv_y
        out[i] = found


@_jit
def _reading(
    z_star: float, kind: int, normal: float, aux: float, sigma: float, lam: float, z_max: float
) -> float:
    """One draw of the mixture from its pre-drawn numbers: normal ~ N(0, 1), aux ~ U[0, 1)."""
    if kind == SHORT:
        # inverse CDF of the exponential truncated to [0, min(z*, z_max)]
        top = min(z_star, z_max)
        return -math.log1p(-aux * -math.expm1(-lam * top)) / lam
    if kind == MAX:
        return z_max
    if kind == RAND:
        return aux * z_max
    return z_star + sigma * normal


@_jit
def mixture(
    z_star: Any, kind: Any, normal: Any, aux: Any, sigma: float, lam: float, z_max: float,
    out: Any,
) -> None:  # fmt: skip
    """out[i]: reading i of the mixture (lidar_noise.LidarNoise.sample)."""
    for i in range(z_star.shape[0]):
        out[i] = _reading(z_star[i], kind[i], normal[i], aux[i], sigma, lam, z_max)


@_jit
def lds01_readings(
    z_star: Any, kind: Any, normal: Any, aux: Any, inten_normal: Any, noise: Any,
    mm: Any, intensity: Any,
) -> None:  # fmt: skip
    """What an LDS-01 reports for true ranges z* (m): range in mm (0: no return, or outside
    noise[3]..noise[4] m, or a failure) and its intensity (lidar_noise.lds01_intensity).
    noise: [sigma_hit, lambda_short, z_max, range_min, range_max]."""
    for i in range(z_star.shape[0]):
        z = _reading(z_star[i], kind[i], normal[i], aux[i], noise[0], noise[1], noise[2])
        if kind[i] == MAX or not (noise[3] <= z <= noise[4]):
            z = 0.0
        m = min(max(np.rint(z * 1000.0), 0.0), 65535.0)
        mm[i] = int(m)
        if m > 0.0:
            r = m / 1000.0
            value = (4000.0 * math.exp(-r / 1.5) + 200.0) * (1.0 + 0.05 * inten_normal[i])
            intensity[i] = int(min(max(np.rint(value), 1.0), 65535.0))
        else:
            intensity[i] = 0


def warm_up() -> None:
    """Compile every kernel (or load it from numba's cache) on a one-ray input."""
    one, none = np.zeros(1), np.zeros(0)
    out = np.empty(1)
    cast_geometry(
        one, one, one, none, np.zeros((1, 4)), np.ones((1, 3)), np.zeros((1, 8)), 1.0, out
    )
    cast_geometry(one, one, one, one, np.zeros((1, 4)), np.ones((1, 3)), np.zeros((1, 8)), 1.0, out)
    for slot in (np.zeros(1, np.int64), np.zeros(0, np.int64)):
        cast_boxes(one, one, one, one, 1.0, 0, np.zeros((1, 1, 4)), slot, np.zeros(1, np.intp),
                   one, one, 1.0, out)  # fmt: skip
    cast_grid(np.zeros((1, 1), dtype=bool), one, one, one, 1.0, out)
    arcs = np.zeros((1, 6))
    sensor_rays(arcs, one, 0.0, one, none, none, np.empty(1), np.empty(1), np.empty(1))
    sensor_rays(arcs, one, 0.0, one, one, one, np.empty(1), np.empty(1), np.empty(1))
    kind = np.zeros(1, np.int64)
    mixture(one, kind, one, one, 0.01, 1.0, 3.5, out)
    lds01_readings(
        one, kind, one, one, one, np.ones(5), np.empty(1, np.int64), np.empty(1, np.int64)
    )
