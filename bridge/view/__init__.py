"""The live views of a running bridge: the web page (``--view``) and Foxglove (``--foxglove``).

bridge/view/feed.py reads what the bridge publishes (one more client of its Zenoh session),
bridge/view/server.py serves the page (aiohttp), bridge/view/foxglove.py speaks the Foxglove
WebSocket protocol (foxglove-sdk), bridge/view/hub.py runs them on their own thread, and
bridge/view/replay_view.py feeds them from ``tb3-bridge replay``.
"""

__all__ = ["feed", "hub", "mapimage", "server"]
