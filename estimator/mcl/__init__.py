"""Monte Carlo Localization (Probabilistic Robotics ch. 4 and 8).

The loop and its variants: docs/estimator-models.md §1.8–§1.10, §6.5.

- :mod:`.filter`: :class:`MonteCarloLocalization` (its ``cycle``) and :class:`CycleResult`;
- :mod:`.config`: :class:`MCLConfig`, every setting of the cycle;
- :mod:`.resampling`: stable log-weight normalisation, ESS, low-variance resampling;
- :mod:`.kld`: KLD-sampling bound and bins;
- :mod:`.landmarks`: the landmark model as an MCL sensor model (the lecture's landmark MCL);
- :mod:`.estimate`: clustering and the :class:`PoseEstimate` (3×3 and ROS 6×6 covariance).
"""

from .config import MCLConfig
from .estimate import PoseEstimate, cluster_labels, cluster_labels_reference, estimate_pose
from .filter import (
    CycleResult,
    FreeSpaceMap,
    MonteCarloLocalization,
    SensorModel,
    subsample_beams,
)
from .kld import (
    AMCL_BIN_SIZE,
    bin_keys,
    kld_prefix_count,
    kld_sample_bound,
    kld_sample_bound_reference,
)
from .landmarks import LandmarkSensorModel
from .resampling import (
    effective_sample_size,
    log_mean_exp,
    low_variance_resample,
    low_variance_resample_reference,
    normalize_log_weights,
)

__all__ = [
    "AMCL_BIN_SIZE",
    "CycleResult",
    "FreeSpaceMap",
    "LandmarkSensorModel",
    "MCLConfig",
    "MonteCarloLocalization",
    "PoseEstimate",
    "SensorModel",
    "bin_keys",
    "cluster_labels",
    "cluster_labels_reference",
    "effective_sample_size",
    "estimate_pose",
    "kld_prefix_count",
    "kld_sample_bound",
    "kld_sample_bound_reference",
    "log_mean_exp",
    "low_variance_resample",
    "low_variance_resample_reference",
    "normalize_log_weights",
    "subsample_beams",
]
