"""``tb3-bridge replay``: its extra flags and the work (bridge/offline/tools.py, bridge/offline/replay.py)."""

from bridge.offline.tools import add_replay_arguments as add_arguments
from bridge.offline.tools import run_replay as main

HELP = "offline localization on a recorded log"
__all__ = ["HELP", "add_arguments", "main"]
