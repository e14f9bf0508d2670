"""``tb3-bridge record``: record a running bridge over Zenoh (bridge/offline/record_cmd.py)."""

from bridge.offline.record_cmd import HELP, add_arguments, main

__all__ = ["HELP", "add_arguments", "main"]
