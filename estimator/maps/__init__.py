"""Maps of the lecture: occupancy grids (location-based) and landmark lists (feature-based).

Occupancy grids load from ROS map_server files: a small YAML file (``image``, ``resolution``,
``origin``, ``negate``, ``occupied_thresh``, ``free_thresh``, optional ``mode``) beside a PGM
(P5/P2, 8 or 16 bit) or 8-bit PNG image (docs/protocols/zenoh-ros2.md §5,
docs/estimator-models.md §5.2).
Both are parsed here by hand so the estimator keeps to numpy alone.

Cell values follow nav_msgs/OccupancyGrid: -1 unknown, 0 free, 100 occupied (scale and raw
modes also give values in between). Row 0 of ``OccupancyGrid.data`` is the lowest y: the image
is flipped on load, because the image's top row is the map's maximum y.
"""

from estimator.maps.grid import FREE, OCCUPIED, UNKNOWN, FeatureMap, MapError, OccupancyGrid
from estimator.maps.images import MAX_MAP_CELLS, decode_image
from estimator.maps.mapfile import (
    BUILTIN_MAPS,
    MapMetadata,
    builtin_map_path,
    load_map,
    parse_map_yaml,
)

__all__ = [
    "BUILTIN_MAPS",
    "FREE",
    "MAX_MAP_CELLS",
    "OCCUPIED",
    "UNKNOWN",
    "FeatureMap",
    "MapError",
    "MapMetadata",
    "OccupancyGrid",
    "builtin_map_path",
    "decode_image",
    "load_map",
    "parse_map_yaml",
]
