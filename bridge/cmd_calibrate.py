"""``tb3-bridge calibrate``: learn the beam model's parameters from a log (bridge/offline/calibrate.py)."""

from bridge.offline.calibrate import HELP, add_arguments, main

__all__ = ["HELP", "add_arguments", "main"]
