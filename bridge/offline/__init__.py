"""Offline tools: ``replay``, ``record``, ``map-from-log``, ``eval`` and ``calibrate``."""
