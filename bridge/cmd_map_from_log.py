"""``tb3-bridge map-from-log``: occupancy-grid mapping with known poses (bridge/offline/tools.py)."""

from bridge.offline.tools import add_map_arguments as add_arguments
from bridge.offline.tools import run_map_from_log as main

HELP = "build a map_server map from a log's scans at known poses"
__all__ = ["HELP", "add_arguments", "main"]
