"""A fleet of bridges on one Zenoh network (docs/fleet.md): ``tb3-bridge sim --robots N``
(bridge/fleet/sim.py), ``tb3-bridge router`` (router.py) and ``tb3-bridge fleet`` (view.py)."""

__all__: list[str] = []
