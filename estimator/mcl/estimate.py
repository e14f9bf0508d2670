"""The pose estimate of a particle set (nav2_amcl's clustering, docs/estimator-models.md §2.4).

Particles are binned on AMCL's grid (0.5 m × 0.5 m × 10°); occupied bins that touch in the
26-neighbourhood (θ wrapping at ±π) form clusters. Unlike AMCL only bins holding at least
the mean weight per occupied bin and 1 % of the heaviest bin's weight seed clusters (lighter
bins join an adjacent one): random
particles spread over the whole map would otherwise connect everything into one cluster
whose mean lies nowhere. The estimate is the weighted mean of the
heaviest cluster, with a circular mean yaw atan2(Σw sinθ, Σw cosθ). Its covariance is that
of the whole set, as AMCL publishes it: a multimodal cloud must not look certain because its
strongest mode is tight. Unlike AMCL (which fills only xx, xy, yy and yaw-yaw) the full 3×3
matrix of [x, y, wrapped yaw deviation] is kept, x–yaw cross terms included; it is positive
semi-definite by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tb3_common.angles import wrap_angle

from .kld import AMCL_BIN_SIZE, BIN_INDEX_OFFSET

__all__ = ["PoseEstimate", "cluster_labels", "cluster_labels_reference", "estimate_pose"]


@dataclass(frozen=True)
class PoseEstimate:
    """x, y (m), yaw (rad) in the map frame; covariance (3, 3) over [x, y, yaw].

    n_particles: size of the set; ess: its effective sample size; cluster_weight: share of the
    total weight in the cluster the pose comes from; n_clusters: how many clusters there are.
    """

    x: float
    y: float
    yaw: float
    covariance: np.ndarray = field(repr=False)
    n_particles: int
    ess: float
    cluster_weight: float = 1.0
    n_clusters: int = 1

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.yaw)

    def covariance_6x6(self) -> list[float]:
        """36 floats, ROS row-major over (x, y, z, roll, pitch, yaw); z/roll/pitch rows zero."""
        out = [0.0] * 36
        idx = (0, 1, 5)
        for i, a in enumerate(idx):
            for j, b in enumerate(idx):
                out[6 * a + b] = float(self.covariance[i, j])
        return out


def _bin_coords(poses: np.ndarray, bin_size: tuple[float, float, float]) -> tuple[np.ndarray, int]:
    n_theta = max(1, round(2 * math.pi / bin_size[2]))
    ix = np.floor(poses[:, 0] / bin_size[0]).astype(np.int64) + BIN_INDEX_OFFSET
    iy = np.floor(poses[:, 1] / bin_size[1]).astype(np.int64) + BIN_INDEX_OFFSET
    it = np.floor((poses[:, 2] + math.pi) / (2 * math.pi) * n_theta).astype(np.int64) % n_theta
    return np.stack([ix, iy, it], axis=1), n_theta


def _pack(c: np.ndarray, n_theta: int) -> np.ndarray:
    return (c[..., 0] * (2 * BIN_INDEX_OFFSET) + c[..., 1]) * n_theta + c[..., 2]


_OFFSETS = np.array(
    [
        (a, b, c)
        for a in (-1, 0, 1)
        for b in (-1, 0, 1)
        for c in (-1, 0, 1)
        if (a, b, c) != (0, 0, 0)
    ]
)  # the 26-neighbourhood


def _core_bins(inverse: np.ndarray, k: int, weights: np.ndarray | None) -> np.ndarray:
    """Bins that seed clusters: all of them without weights (AMCL); with weights those holding
    at least the mean weight per occupied bin and 1 % of the heaviest bin's — a sprinkle of
    random particles over the whole map must not join every bin into one cluster."""
    if weights is None:
        return np.ones(k, dtype=bool)
    bw = np.bincount(inverse, weights=weights, minlength=k)
    return bw >= max(float(bw.sum()) / k, 0.01 * float(bw.max())) * (1.0 - 1e-9)


def cluster_labels(
    poses: np.ndarray,
    weights: np.ndarray | None = None,
    bin_size: tuple[float, float, float] = AMCL_BIN_SIZE,
) -> np.ndarray:
    """Cluster index of every pose: connected components of occupied bins (26-neighbourhood).

    poses: (M, 3); weights: optional (M,). Without weights every occupied bin takes part
    (AMCL). With weights, components are formed by the core bins (:func:`_core_bins`); a
    lighter bin joins the cluster of an adjacent core bin (the lowest label) or, with none
    adjacent, is noise (label −1). Returns (M,) int64 labels −1, 0..C−1. Vectorised: bins by
    sorting, neighbours by binary search, components by min-label propagation with pointer
    jumping.
    """
    coords, n_theta = _bin_coords(np.asarray(poses, dtype=np.float64), bin_size)
    keys = _pack(coords, n_theta)
    uniq, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    k = uniq.size
    core = _core_bins(inverse, k, weights)
    bins = coords[first]
    nb = bins[:, None, :] + _OFFSETS[None, :, :]  # (k, 26, 3): all neighbours at once
    nb[..., 2] %= n_theta
    nk = _pack(nb, n_theta)
    pos = np.minimum(np.searchsorted(uniq, nk), k - 1)
    neighbour = np.where(uniq[pos] == nk, pos, -1)
    a, col = np.nonzero(neighbour >= 0)
    b = neighbour[a, col]

    keep = core[a] & core[b]
    a, b = a[keep], b[keep]
    label = np.arange(k)
    while a.size:
        new = label.copy()
        np.minimum.at(new, a, label[b])
        np.minimum.at(new, b, label[a])
        new = new[new]  # pointer jumping: follow the chain of smaller labels
        if np.array_equal(new, label):
            break
        label = new
    label = np.where(core, label, -1)
    if not core.all():  # lighter bins join an adjacent core cluster
        big = np.iinfo(np.int64).max
        nb_label = np.where(neighbour >= 0, label[np.maximum(neighbour, 0)], -1)
        nb_label = np.where(nb_label >= 0, nb_label, big).min(axis=1)
        label = np.where(core, label, np.where(nb_label < big, nb_label, -1))
    roots = np.unique(label[label >= 0])
    compact = np.where(label >= 0, np.searchsorted(roots, label), -1)
    return compact[inverse].astype(np.int64)


def cluster_labels_reference(
    poses: np.ndarray,
    weights: np.ndarray | None = None,
    bin_size: tuple[float, float, float] = AMCL_BIN_SIZE,
) -> np.ndarray:
    """Loop reference: flood fill over a dict of core bins, then attach the lighter ones."""
    coords, n_theta = _bin_coords(np.asarray(poses, dtype=np.float64), bin_size)
    cells = [tuple(int(v) for v in c) for c in coords]
    mass: dict[tuple[int, ...], float] = {}
    for i, c in enumerate(cells):
        mass[c] = mass.get(c, 0.0) + (1.0 if weights is None else float(weights[i]))
    mean = sum(mass.values()) / len(mass)
    level = max(mean, 0.01 * max(mass.values())) * (1.0 - 1e-9)
    core = {c for c, m in mass.items() if weights is None or m >= level}

    def around(c: tuple[int, ...]) -> list[tuple[int, int, int]]:
        return [
            (c[0] + dx, c[1] + dy, (c[2] + dt) % n_theta)
            for dx in (-1, 0, 1)
            for dy in (-1, 0, 1)
            for dt in (-1, 0, 1)
            if (dx, dy, dt) != (0, 0, 0)
        ]

    comp: dict[tuple[int, ...], int] = {}
    n_comp = 0
    for start in sorted(core):
        if start in comp:
            continue
        comp[start] = n_comp
        stack = [start]
        while stack:
            for nb in around(stack.pop()):
                if nb in core and nb not in comp:
                    comp[nb] = n_comp
                    stack.append(nb)
        n_comp += 1
    for c in mass:
        if c not in core:
            labels = [comp[nb] for nb in around(c) if nb in core]
            comp[c] = min(labels) if labels else -1
    return np.array([comp[c] for c in cells], dtype=np.int64)


def _wsum(w: np.ndarray, x: np.ndarray) -> float:
    return float(np.einsum("i,i->", w, x))


def estimate_pose(
    particles: np.ndarray,
    weights: np.ndarray,
    bin_size: tuple[float, float, float] = AMCL_BIN_SIZE,
) -> PoseEstimate:
    """Mean of the heaviest cluster, whole-set covariance (module doc).

    particles: (M, 3) [x, y, θ]; weights: (M,) normalised.
    """
    p = np.asarray(particles, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    labels = cluster_labels(p, w, bin_size)
    member = labels >= 0
    cw = np.bincount(labels[member], weights=w[member])
    best = int(np.argmax(cw))
    sel = labels == best
    ws = w[sel] / cw[best] if cw[best] > 0 else np.full(int(sel.sum()), 1.0 / sel.sum())
    ps = p[sel]
    # einsum, not @: BLAS threads on a busy 2-core machine made this 6× slower (50 000 particles)
    x, y = _wsum(ws, ps[:, 0]), _wsum(ws, ps[:, 1])
    yaw = math.atan2(_wsum(ws, np.sin(ps[:, 2])), _wsum(ws, np.cos(ps[:, 2])))
    # whole-set covariance about the whole-set mean (AMCL), yaw deviations wrapped
    mean_yaw = math.atan2(_wsum(w, np.sin(p[:, 2])), _wsum(w, np.cos(p[:, 2])))
    d = np.empty_like(p)
    d[:, 0] = p[:, 0] - _wsum(w, p[:, 0])
    d[:, 1] = p[:, 1] - _wsum(w, p[:, 1])
    d[:, 2] = wrap_angle(p[:, 2] - mean_yaw)
    cov = np.einsum("mi,mj->ij", d * w[:, None], d)
    return PoseEstimate(
        x=x,
        y=y,
        yaw=yaw,
        covariance=cov,
        n_particles=int(p.shape[0]),
        ess=1.0 / _wsum(w, w),
        cluster_weight=float(cw[best]),
        n_clusters=int(cw.size),
    )
