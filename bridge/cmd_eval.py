"""``tb3-bridge eval``: relation errors (Kümmerle et al. 2009) and ATE of a pose file (bridge/offline/tools.py)."""

from bridge.offline.tools import add_eval_arguments as add_arguments
from bridge.offline.tools import run_eval as main

HELP = "accuracy of estimated poses: relation errors or absolute trajectory error"
__all__ = ["HELP", "add_arguments", "main"]
