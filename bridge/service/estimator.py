"""The service's estimator from its configuration: the beam model's ray caster, the
:class:`~bridge.service.localizer.Localizer`, and NS/initialpose requests applied to it.
Each runs on the service's estimator thread (bridge/service/core.py).
"""

from __future__ import annotations

import logging

from bridge.config import BridgeConfig
from bridge.net.payloads import InitialPoseCommand
from bridge.service.devices import lidar_limits
from bridge.service.localizer import Localizer, cov3_from_ros
from drivers.tb3_models import TB3Model
from estimator.maps import OccupancyGrid
from estimator.mcl import MCLConfig
from estimator.mcl.quality import QualityConfig
from estimator.mcl.recovery import RecoveryConfig
from estimator.raycast import RayCaster, make_ray_caster

__all__ = ["build_localizer", "build_ray_caster", "initialize"]

log = logging.getLogger(__name__)


def build_ray_caster(grid: OccupancyGrid, cfg: BridgeConfig) -> RayCaster:
    """The beam model's lookup table: it depends on the map and the lidar's range only, so
    the service builds it (or loads it from its disk cache, ~15 ms) before any device starts —
    on a map's first run the build takes 10-20 s."""
    _, range_max = lidar_limits(cfg.devices.lidar_model)
    max_range = float(dict(cfg.beam_model).get("max_range", range_max))
    caster = make_ray_caster(grid, max_range, "auto")
    log.info("ray caster: %s", caster.summary())
    if caster.build_time_s > 2.0:
        log.warning(
            "built the ray-casting table for this map in %.0f s (cached for the next runs)",
            caster.build_time_s,
        )
    return caster


def build_localizer(
    grid: OccupancyGrid, cfg: BridgeConfig, model: TB3Model, caster: RayCaster | None
) -> Localizer:
    """The MCL localizer for ``model``'s laser, the configured lidar and filter settings."""
    range_min, range_max = lidar_limits(cfg.devices.lidar_model)
    mcl_kw = dict(cfg.mcl)
    if cfg.estimator.particles is not None:
        mcl_kw["particles"] = cfg.estimator.particles
    if cfg.command == "sim":
        mcl_kw.setdefault("seed", cfg.sim.seed)
    return Localizer(
        grid,
        laser_pose=model.laser_pose,  # the model's description (drivers/tb3_models.py)
        range_min=range_min,
        range_max=range_max,
        config=MCLConfig(**mcl_kw),
        beam_params=dict(cfg.beam_model),
        caster=caster,
        quality=QualityConfig(**cfg.quality),
        recovery=RecoveryConfig(**cfg.recovery),
    )


def initialize(localizer: Localizer, cmd: InitialPoseCommand) -> None:
    """An NS/initialpose request, converted to the Localizer's plain values."""
    if cmd.global_localization:
        localizer.initialize_global()
    else:
        cov = None if cmd.covariance is None else cov3_from_ros(cmd.covariance)
        localizer.initialize_pose((cmd.x, cmd.y, cmd.yaw), cov)
