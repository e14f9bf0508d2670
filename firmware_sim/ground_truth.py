"""The emulated robot's true pose on Zenoh: ``NS/sim/ground_truth`` (README, "Keys").

Used by ``python -m firmware_sim`` when given a Zenoh option, so a bridge in another process
(or anyone) can compare its estimate with the truth. Payload: JSON
``{"stamp", "x", "y", "yaw"}`` (epoch s, m, m, rad in (-π, π]) at 25 Hz (≥ 20 Hz required).

firmware_sim does not import the bridge (docs/architecture.md), so the Zenoh configuration and
the payload come from :mod:`tb3_common.zenoh_shared`, which the bridge uses too; the flags mean
what they mean for ``tb3-bridge``.
"""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from tb3_common.zenoh_shared import encode_ground_truth, ground_truth_key
from tb3_common.zenoh_shared import zenoh_config as _zenoh_config

__all__ = ["GROUND_TRUTH_HZ", "add_arguments", "publish_ground_truth", "wanted", "zenoh_config"]

GROUND_TRUTH_HZ = 25.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    z = p.add_argument_group(
        "Zenoh (publish the true pose on NS/sim/ground_truth when any is given)"
    )
    z.add_argument(
        "--zenoh-listen",
        metavar="ENDPOINT",
        action="append",
        help="e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    z.add_argument(
        "--zenoh-connect", metavar="ENDPOINT", action="append", help="a peer or router (repeatable)"
    )
    z.add_argument(
        "--zenoh-config",
        metavar="FILE.json5",
        type=Path,
        help="a Zenoh config file, passed through",
    )
    z.add_argument(
        "--zenoh-multicast", choices=("on", "off"), help="multicast scouting (default: Zenoh's, on)"
    )
    z.add_argument("--namespace", metavar="NS", default="tb3", help="key prefix (default: tb3)")


def wanted(args: argparse.Namespace) -> bool:
    return bool(args.zenoh_listen or args.zenoh_connect or args.zenoh_config)


def zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    multicast = None if args.zenoh_multicast is None else args.zenoh_multicast == "on"
    return _zenoh_config(
        args.zenoh_config,
        listen=args.zenoh_listen or (),
        connect=args.zenoh_connect or (),
        multicast_scouting=multicast,
    )


async def publish_ground_truth(
    session: zenoh.Session,
    namespace: str,
    ground_truth: Callable[[], tuple[float, float, float, float]],
    rate_hz: float = GROUND_TRUTH_HZ,
) -> None:
    """Put ``ground_truth()`` = (stamp, x, y, yaw) on ``NS/sim/ground_truth`` until cancelled."""
    pub: Any = session.declare_publisher(
        ground_truth_key(namespace), encoding=zenoh.Encoding.APPLICATION_JSON, express=True
    )
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    try:
        while True:
            pub.put(encode_ground_truth(*ground_truth()))
            next_t += 1.0 / rate_hz
            await asyncio.sleep(max(0.0, next_t - loop.time()))
    finally:
        pub.undeclare()
