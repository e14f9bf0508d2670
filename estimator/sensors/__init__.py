"""Measurement models: beam, likelihood field, landmarks; and learning Θ.

The models and their sources: docs/estimator-models.md §1.5–§1.7, §6.4.
"""

from estimator.sensors.beam import (
    BeamModel,
    BeamModelParams,
    beam_component_densities,
    beam_range_finder_model,
    beam_range_finder_model_reference,
    normal_cdf,
    preprocess_ranges,
    sample_beam_range_finder_model,
    select_beams,
    sensor_poses,
)
from estimator.sensors.landmark import (
    landmark_log_likelihood,
    landmark_model_known_correspondence,
    predict_feature,
)
from estimator.sensors.learn import learn_intrinsic_parameters
from estimator.sensors.likelihood_field import (
    LikelihoodFieldModel,
    likelihood_field_range_finder_model_reference,
)

__all__ = [
    "BeamModel",
    "BeamModelParams",
    "LikelihoodFieldModel",
    "beam_component_densities",
    "beam_range_finder_model",
    "beam_range_finder_model_reference",
    "landmark_log_likelihood",
    "landmark_model_known_correspondence",
    "learn_intrinsic_parameters",
    "likelihood_field_range_finder_model_reference",
    "normal_cdf",
    "predict_feature",
    "preprocess_ranges",
    "sample_beam_range_finder_model",
    "select_beams",
    "sensor_poses",
]
