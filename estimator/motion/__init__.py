"""Motion models of the lecture and Probabilistic Robotics ch. 5 (pure numpy).

The models and their sources: docs/estimator-models.md §1.1–§1.4, §2.3, §6.1–§6.3.

- :mod:`.odometry`: sample_motion_model_odometry / motion_model_odometry (Tables 5.5, 5.6)
  with nav2's in-place and reverse guards;
- :mod:`.velocity`: the book's velocity model with γ̂ (Tables 5.1, 5.3);
- :mod:`.diff_drive`: the lecture's wheel-velocity differential drive, (u_l, u_r) and (u_tr, u_rot);
- :mod:`.car`: the lecture's simple car models, versions 1–3;
- :mod:`.with_map`: sample_motion_model_with_map and p(x_t | u_t, x_{t−1}) · p(x_t | m);
- :mod:`.noise`: sample(b²), prob(a, b²), angle helpers.
"""

from .car import (
    sample_simple_car_v1,
    sample_simple_car_v2,
    sample_simple_car_v3,
    simple_car_v1,
    simple_car_v2,
    simple_car_v3,
)
from .diff_drive import (
    action_noise_scales,
    diff_drive_model,
    sample_diff_drive,
    sample_diff_drive_reference,
    sample_diff_drive_tr_rot,
    tr_rot_to_wheels,
    wheels_to_tr_rot,
)
from .noise import angle_diff, log_prob, prob, sample, sample_normal_book, wrap_angle
from .odometry import (
    MIN_TRANS_FOR_ROT1_M,
    log_motion_model_odometry,
    motion_model_odometry,
    motion_model_odometry_reference,
    odometry_deltas,
    sample_motion_model_odometry,
    sample_motion_model_odometry_reference,
)
from .velocity import (
    log_motion_model_velocity,
    motion_model_velocity,
    sample_motion_model_velocity,
    sample_motion_model_velocity_reference,
    velocity_from_poses,
)
from .with_map import free_space_prior, motion_model_with_map, sample_motion_model_with_map

__all__ = [
    "MIN_TRANS_FOR_ROT1_M",
    "action_noise_scales",
    "angle_diff",
    "diff_drive_model",
    "free_space_prior",
    "log_motion_model_odometry",
    "log_motion_model_velocity",
    "log_prob",
    "motion_model_odometry",
    "motion_model_odometry_reference",
    "motion_model_velocity",
    "motion_model_with_map",
    "odometry_deltas",
    "prob",
    "sample",
    "sample_diff_drive",
    "sample_diff_drive_reference",
    "sample_diff_drive_tr_rot",
    "sample_motion_model_odometry",
    "sample_motion_model_odometry_reference",
    "sample_motion_model_velocity",
    "sample_motion_model_velocity_reference",
    "sample_motion_model_with_map",
    "sample_normal_book",
    "sample_simple_car_v1",
    "sample_simple_car_v2",
    "sample_simple_car_v3",
    "simple_car_v1",
    "simple_car_v2",
    "simple_car_v3",
    "tr_rot_to_wheels",
    "velocity_from_poses",
    "wheels_to_tr_rot",
    "wrap_angle",
]
