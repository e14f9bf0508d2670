"""Which beams of a scan MCL weights: an even spread over the usable returns."""

from __future__ import annotations

import numpy as np

__all__ = ["subsample_beams"]


def subsample_beams(ranges: np.ndarray, max_beams: int) -> np.ndarray:
    """Indices of at most ``max_beams`` beams, evenly spread over the usable ones.

    ranges: (B,) — NaN = no data (dropped), 0 = no return (kept only when too few valid
    returns remain: subsampling first and dropping afterwards can leave a third of the beams,
    docs/estimator-models.md §2.6). Returns sorted (≤ max_beams,) int64.
    """
    r = np.asarray(ranges)
    valid = np.flatnonzero(np.isfinite(r) & (r > 0))
    if 0 < max_beams < valid.size:
        return valid[np.linspace(0, valid.size - 1, max_beams).round().astype(np.int64)]
    if max_beams == 0 or valid.size == max_beams:
        return np.flatnonzero(~np.isnan(r)) if max_beams == 0 else valid
    zeros = np.flatnonzero(r == 0)
    extra = (
        zeros[
            np.linspace(0, zeros.size - 1, min(zeros.size, max_beams - valid.size))
            .round()
            .astype(np.int64)
        ]
        if zeros.size
        else zeros
    )
    return np.sort(np.concatenate([valid, extra]))
