"""The likelihood-field range-finder model (Probabilistic Robotics Table 6.3;
docs/estimator-models.md §1.7).

Each beam's end point is projected into the map; its density is
z_hit·prob(dist, σ_hit²) + z_rand/z_max, with dist the distance from the end point to the
nearest occupied cell (unknown cells are not obstacles, as nav2_amcl's distance field;
docs/estimator-models.md §2.2). Max-range readings (and no-returns) are dropped; NaN beams
are skipped.
The distance field is computed once, saturated at max_dist (nav2: 2 m), with the exact
Euclidean distance transform of estimator.raycast.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estimator.maps import OccupancyGrid
from estimator.raycast import distance_transform
from estimator.sensors.beam import BeamModelParams, preprocess_ranges, select_beams, sensor_poses

__all__ = ["LikelihoodFieldModel", "likelihood_field_range_finder_model_reference"]


def _prob(a: Any, b2: float) -> np.ndarray:
    """prob(a, b²): the zero-mean normal density with variance b² at a."""
    return np.exp(-0.5 * np.asarray(a) ** 2 / b2) / math.sqrt(2.0 * math.pi * b2)


class LikelihoodFieldModel:
    """log p(z_t | x_t, m) per particle by the likelihood field, precomputed per map cell.

    grid, params (z_hit, z_rand, sigma_hit, max_range are used; z_short and z_max are not
    part of this model), laser_pose (x, y, yaw) in the robot frame, max_beams as BeamModel,
    max_dist: m, the distance field saturates there and off-map end points get it.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        params: BeamModelParams | None = None,
        laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        max_beams: int | None = 60,
        range_min: float = 0.0,
        max_dist: float = 2.0,
    ):
        self.grid = grid
        self.params = params if params is not None else BeamModelParams()
        self.laser_pose = (float(laser_pose[0]), float(laser_pose[1]), float(laser_pose[2]))
        self.max_beams = max_beams
        self.range_min = float(range_min)
        self.max_dist = float(max_dist)
        dist = distance_transform(grid.occupied_mask) * grid.resolution
        dist = np.minimum(dist, self.max_dist)
        # One cell of rim around the map holds the off-map value (dist = max_dist).
        self.distance_field = np.pad(dist, 1, constant_values=self.max_dist)
        p = self.params
        density = p.z_hit * _prob(self.distance_field, p.sigma_hit**2) + p.z_rand / p.max_range
        self._log_field = np.log(density).ravel()

    def log_likelihood(self, particles: np.ndarray, ranges: Any, angles: Any) -> np.ndarray:
        """particles (M, 3), ranges (B,), angles (B,) → (M,) log-likelihood."""
        z = preprocess_ranges(ranges, self.params.max_range, self.range_min)
        angles = np.asarray(angles, dtype=np.float64).reshape(-1)
        if angles.shape != z.shape:
            raise ValueError(f"{z.shape[0]} ranges but {angles.shape[0]} angles")
        usable = np.where(z >= self.params.max_range, np.nan, z)  # Table 6.3: skip z = z_max
        idx = select_beams(usable, self.max_beams)
        z, a = usable[idx], angles[idx]
        poses = sensor_poses(particles, self.laser_pose)
        if z.size == 0:
            return np.zeros(poses.shape[0])
        out = np.zeros(poses.shape[0])
        block = max(1, (1 << 17) // z.size)  # keep each (block, B) temporary in the CPU cache
        for start in range(0, poses.shape[0], block):
            out[start : start + block] = self._block(poses[start : start + block], z, a)
        return out

    def _block(self, poses: np.ndarray, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        # End points x_z = x_sens + z (cos(θ+α), sin(θ+α)) in grid coordinates (+1 for the rim).
        u, v = self.grid.world_to_grid(poses[:, 0], poses[:, 1])
        phi = poses[:, 2] - self.grid.origin[2]
        c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
        ca, sa = np.cos(a)[None, :], np.sin(a)[None, :]
        zr = z / self.grid.resolution
        eu = (u + 1.0)[:, None] + zr * (c * ca - s * sa)
        ev = (v + 1.0)[:, None] + zr * (s * ca + c * sa)
        hp, wp = self.distance_field.shape
        i = np.clip(np.floor(eu), 0, wp - 1).astype(np.int64)
        j = np.clip(np.floor(ev), 0, hp - 1).astype(np.int64)
        return self._log_field.take(j * wp + i).sum(axis=1)


def likelihood_field_range_finder_model_reference(
    z: Any,
    particles: np.ndarray,
    angles: Any,
    grid: OccupancyGrid,
    params: BeamModelParams,
    laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    max_dist: float = 2.0,
) -> np.ndarray:
    """Table 6.3 as a loop; dist by brute force over the occupied cells. z (B,) readings → (M,)."""
    occ_col, occ_row = np.nonzero(grid.occupied_mask.T)
    ox, oy = grid.cell_to_world(occ_col, occ_row)
    xs, ys, ths = laser_pose
    out = np.zeros(len(particles))
    for m, (x, y, th) in enumerate(np.asarray(particles, dtype=np.float64).reshape(-1, 3)):
        log_q = 0.0
        for zk, ak in zip(np.asarray(z, float), np.asarray(angles, float), strict=True):
            if math.isnan(zk) or zk >= params.max_range:
                continue
            x_z = x + xs * math.cos(th) - ys * math.sin(th) + zk * math.cos(th + ths + ak)
            y_z = y + xs * math.sin(th) + ys * math.cos(th) + zk * math.sin(th + ths + ak)
            col, row = grid.world_to_cell(x_z, y_z)
            if not grid.in_bounds(col, row) or ox.size == 0:
                dist = max_dist
            else:
                cx, cy = grid.cell_to_world(col, row)  # the field is sampled at cell centres
                dist = min(float(np.min(np.hypot(ox - cx, oy - cy))), max_dist)
            q = (
                params.z_hit
                * math.exp(-0.5 * dist**2 / params.sigma_hit**2)
                / math.sqrt(2 * math.pi * params.sigma_hit**2)
            )
            log_q += math.log(q + params.z_rand / params.max_range)
        out[m] = log_q
    return out
