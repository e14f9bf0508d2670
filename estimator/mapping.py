"""Occupancy-grid mapping with known poses (Probabilistic Robotics, Table 9.1 / 9.2).

Each cell keeps the log-odds l = log(p / (1 − p)) of being occupied. For every scan, the
inverse sensor model lowers l in the cells a beam passed through and raises it in the cell
where the beam ended (a beam at or beyond max range marks only free space, up to
``usable_range``). Per scan a cell is updated once: "hit" wins over "passed through".
The result is written as a ROS map_server map (trinary PGM + YAML, docs/protocols/zenoh-ros2.md §5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["LogOddsMap", "occupancy_grid_mapping", "write_map_server_map"]

# Inverse sensor model probabilities: two free observations take a cell below map_server's
# free threshold (0.196); one hit takes it above the occupied threshold (0.65)
P_OCC = 0.75
P_FREE = 0.3


@dataclass
class LogOddsMap:
    log_odds: np.ndarray  # (H, W) float32, row 0 = lowest y
    resolution: float
    origin: tuple[float, float]  # world (x, y) of cell (0, 0)'s lower-left corner

    def probabilities(self) -> np.ndarray:
        return 1.0 - 1.0 / (1.0 + np.exp(self.log_odds))

    def trinary(self, occupied_thresh: float = 0.65, free_thresh: float = 0.196) -> np.ndarray:
        """(H, W) int8: 100 occupied, 0 free, −1 unknown, as map_server classifies."""
        p = self.probabilities()
        out = np.full(p.shape, -1, dtype=np.int8)
        out[p >= occupied_thresh] = 100
        out[p <= free_thresh] = 0
        return out


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def occupancy_grid_mapping(
    laser_poses: np.ndarray,
    ranges: list[np.ndarray] | np.ndarray,
    angles: list[np.ndarray] | np.ndarray,
    *,
    max_range: float,
    usable_range: float | None = None,
    min_range: float = 0.0,
    resolution: float = 0.05,
    margin: float = 1.0,
    p_occ: float = P_OCC,
    p_free: float = P_FREE,
) -> LogOddsMap:
    """Build a log-odds map from scans taken at known laser poses.

    laser_poses: (K, 3) [x, y, theta] of the laser in the map frame; ranges[k]: (B_k,) metres;
    angles[k]: (B_k,) beam angles in the laser frame (or one (B,) array for all scans).
    Readings ≥ max_range (or NaN / ≤ min_range) are "no return": free space up to usable_range.
    """
    poses = np.asarray(laser_poses, dtype=np.float64)
    k = len(poses)
    usable = float(usable_range if usable_range is not None else max_range)
    shared_angles = np.ndim(angles) == 1 and not isinstance(angles, list)
    beams: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per scan: end x, end y, is_hit
    for i in range(k):
        z = np.asarray(ranges[i], dtype=np.float64)
        a = np.asarray(angles if shared_angles else angles[i], dtype=np.float64)
        valid = np.isfinite(z) & (z > min_range)
        hit = valid & (z < max_range) & (z <= usable)
        length = np.where(hit, z, usable)
        keep = valid | ~np.isfinite(z)  # NaN: skip; inf: treat as no return
        keep &= ~np.isnan(z)
        th = poses[i, 2] + a[keep]
        beams.append(
            (
                poses[i, 0] + length[keep] * np.cos(th),
                poses[i, 1] + length[keep] * np.sin(th),
                hit[keep],
            )
        )
    all_x = np.concatenate([poses[:, 0]] + [b[0] for b in beams])
    all_y = np.concatenate([poses[:, 1]] + [b[1] for b in beams])
    x0, y0 = float(all_x.min()) - margin, float(all_y.min()) - margin
    w = int(math.ceil((float(all_x.max()) + margin - x0) / resolution))
    h = int(math.ceil((float(all_y.max()) + margin - y0) / resolution))
    if w * h > 100_000_000:
        raise ValueError(
            f"map would be {w}×{h} cells; use a coarser resolution or a smaller usable_range"
        )
    log_odds = np.zeros(h * w, dtype=np.float32)
    l_occ, l_free = _logit(p_occ), _logit(p_free)
    step = resolution / 2
    for i, (ex, ey, hit) in enumerate(beams):
        px, py = poses[i, 0], poses[i, 1]
        dx, dy = ex - px, ey - py
        dist = np.hypot(dx, dy)
        n = np.maximum((dist / step).astype(np.int64), 1)
        # sample every beam at half-cell steps, stopping half a cell short of its end
        idx = np.repeat(np.arange(len(n)), n)
        t = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
        fx = px + dx[idx] * t
        fy = py + dy[idx] * t
        free = np.unique(
            ((fy - y0) / resolution).astype(np.int64) * w
            + ((fx - x0) / resolution).astype(np.int64)
        )
        occ = np.unique(
            ((ey[hit] - y0) / resolution).astype(np.int64) * w
            + ((ex[hit] - x0) / resolution).astype(np.int64)
        )
        free = np.setdiff1d(free, occ, assume_unique=True)
        log_odds[free] += l_free
        log_odds[occ] += l_occ
    return LogOddsMap(log_odds.reshape(h, w), resolution, (x0, y0))


def write_map_server_map(
    cells: np.ndarray, resolution: float, origin: tuple[float, float], yaml_path: str | Path
) -> Path:
    """Write (H, W) int8 cells (100/0/−1, row 0 = lowest y) as a trinary PGM + YAML pair."""
    yaml_path = Path(yaml_path)
    pgm_path = yaml_path.with_suffix(".pgm")
    img: np.ndarray = np.full(cells.shape, 205, dtype=np.uint8)  # map_saver's unknown grey
    img[cells == 0] = 254
    img[cells == 100] = 0
    img = img[::-1]  # image top row = max y
    h, w = img.shape[0], img.shape[1]
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    pgm_path.write_bytes(f"P5\n# tb3-bridge map-from-log\n{w} {h}\n255\n".encode() + img.tobytes())
    yaml_path.write_text(
        f"image: {pgm_path.name}\n"
        "mode: trinary\n"
        f"resolution: {resolution}\n"
        f"origin: [{origin[0]:.6f}, {origin[1]:.6f}, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
    )
    return yaml_path
