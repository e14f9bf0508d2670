"""The fleet's pieces in-process, on the real Zenoh library on loopback (scouting off): each
robot's cmd_vel stays its own and wildcard puts are refused; the fleet table follows the
liveliness tokens; the router's config; the namespace pattern and the sim's start poses.
The processes together: tests/test_fleet_e2e.py and tests/test_fleet_sim_robots.py."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
from pathlib import Path

import pytest
from bridge_helpers import session_pair
from waiting import wait_for

from bridge.cli import parse_args
from bridge.config import BridgeConfig, ZenohSettings
from bridge.fleet.arguments import namespaces
from bridge.fleet.router import router_config
from bridge.fleet.sim import fleet_summary, loop_start_poses
from bridge.fleet.view import FleetTable, table_text
from bridge.net.payloads import CmdVel
from bridge.net.zenoh_io import ZenohIO
from firmware_sim.fleet_world import FOOTPRINTS
from firmware_sim.patrol import default_patrol
from firmware_sim.start_poses import check_start_poses
from firmware_sim.world import load_world

NAMES = ("tb3_1", "tb3_2", "tb3_3")


async def test_cmd_vel_reaches_only_its_robot_and_wildcard_puts_are_refused() -> None:
    loop = asyncio.get_running_loop()
    got: dict[str, list[CmdVel]] = {n: [] for n in NAMES}
    with session_pair() as (robots, operator, _):
        ios = [ZenohIO(robots, n, loop=loop, on_cmd_vel=got[n].append) for n in NAMES]
        try:
            await asyncio.sleep(0.3)  # the subscriptions reach the other peer
            operator.put("tb3_2/cmd_vel", json.dumps({"linear": 0.1, "angular": 0.2}))
            await wait_for(lambda: got["tb3_2"], 5, "tb3_2's command")
            for key in ("*/cmd_vel", "**", "tb3_$*/cmd_vel", "tb3_1/*"):
                operator.put(key, json.dumps({"linear": 0.2, "angular": 0.0}))

            def refused(io: ZenohIO) -> int:
                return int(io.counters.rejected[("cmd_vel", "wildcard")])

            await wait_for(lambda: [refused(io) for io in ios] == [4, 3, 3], 5, "refusals")
            await asyncio.sleep(0.2)
            assert got == {"tb3_1": [], "tb3_2": [CmdVel(0.1, 0.2)], "tb3_3": []}
            assert "not addressed to one robot" in ios[0].counters.last_error["cmd_vel"]
            assert ios[0].status()["inbound"]["cmd_vel"]["rejected"] == {"wildcard": 4}
        finally:
            for io in ios:
                io.close()


async def test_wildcard_puts_on_the_ros2_inputs_are_refused_too() -> None:
    """--ros2 bridge: ``*/cmd_vel_ros`` reaches every robot's ROS 2 cmd_vel subscriber."""
    from bridge.config import Ros2Settings
    from bridge.net.ros2 import encode_twist

    loop = asyncio.get_running_loop()
    got: dict[str, list[CmdVel]] = {n: [] for n in NAMES[:2]}
    twist = encode_twist(0.1, 0.2)
    with session_pair() as (robots, operator, _):
        ros2 = Ros2Settings(mode="bridge")
        ios = [ZenohIO(robots, n, loop=loop, on_cmd_vel=got[n].append, ros2=ros2) for n in got]
        try:
            await asyncio.sleep(0.3)
            operator.put("*/cmd_vel_ros", twist)
            operator.put("tb3_2/cmd_vel_ros", twist)
            await wait_for(lambda: got["tb3_2"], 5, "tb3_2's command")

            def refused(io: ZenohIO) -> int:
                return int(io.counters.rejected[("ros2_cmd_vel", "wildcard")])

            await wait_for(lambda: [refused(io) for io in ios] == [1, 1], 5, "refusals")
            assert got["tb3_1"] == [] and len(got["tb3_2"]) == 1
        finally:
            for io in ios:
                io.close()


async def test_fleet_table_adds_and_removes_robots_with_their_tokens() -> None:
    with session_pair() as (robots, viewer, _):
        table = FleetTable()
        subs = [
            viewer.liveliness().declare_subscriber("**/alive/bridge", table.on_alive, history=True),
            viewer.declare_subscriber("**/pose", table.on_data("pose")),
            viewer.declare_subscriber("**/status", table.on_data("status")),
        ]
        tokens = {n: robots.liveliness().declare_token(f"{n}/alive/bridge") for n in NAMES}
        try:
            await wait_for(lambda: [r["name"] for r in table.snapshot()] == list(NAMES), 5, "3")
            pose = {"stamp": 1.0, "x": 0.5, "y": -1.0, "yaw": math.pi / 2}
            status = {
                "devices": {"wheels": {"connected": True}, "lidar": {"connected": False}},
                "pose": {"latency_ms": {"p50": 12.0}},
            }
            robots.put("tb3_2/pose", json.dumps(pose))
            robots.put("tb3_2/status", json.dumps(status))
            robots.put("tb3_2/pose", b"not json")
            robots.put("ghost/pose", json.dumps(pose))  # no token: not a robot of the table
            await wait_for(lambda: table.bad_payloads == 1, 5, "the bad payload counted")
            row = {r["name"]: r for r in table.snapshot()}["tb3_2"]
            assert row["pose"] == pose and row["latency_ms"] == 12.0
            assert row["devices"] == {"wheels": "ok", "lidar": "down"}
            assert row["rate_hz"] == 0.5 and row["last_seen_s"] is not None
            assert "ghost" not in table_text(table.snapshot())
            assert "(+  0.50,  -1.00,  +90°)".replace(" ", "") in table_text(
                table.snapshot()
            ).replace(" ", "")
            tokens.pop("tb3_1").undeclare()
            await wait_for(lambda: "tb3_1" not in table.rows, 5, "tb3_1 to leave")
            assert [r["name"] for r in table.snapshot()] == ["tb3_2", "tb3_3"]
        finally:
            for t in tokens.values():
                t.undeclare()
            for s in subs:
                s.undeclare()


def test_router_config_forces_router_mode_and_listens_where_told(tmp_path: Path) -> None:
    args = argparse.Namespace(listen=["tcp/127.0.0.1:7999"])
    cfg = router_config(args, BridgeConfig())
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    default = router_config(argparse.Namespace(listen=None), BridgeConfig())
    assert json.loads(default.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    # a zenohd config file keeps its own endpoints; the mode is still the router's
    conf = tmp_path / "zenohd.json5"
    conf.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7998"] } }')
    from_file = router_config(
        argparse.Namespace(listen=None), BridgeConfig(zenoh=ZenohSettings(config_file=conf))
    )
    assert json.loads(from_file.get_json("mode")) == "router"
    assert json.loads(from_file.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7998"]


def test_namespace_pattern() -> None:
    assert namespaces("tb3_{i}", 3) == ["tb3_1", "tb3_2", "tb3_3"]
    assert namespaces("lab/robot-{i}", 2) == ["lab/robot-1", "lab/robot-2"]
    for bad in ("tb3", "tb3_{j}", "tb3 {i}", "{i}/*", "a//{i}"):
        with pytest.raises(ValueError, match="namespace-pattern"):
            namespaces(bad, 2)


def test_sim_flags_and_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    args, _ = parse_args(["sim", "--robots", "4", "--namespace-pattern", "r{i}"])
    assert (args.robots, args.namespace_pattern) == (4, "r{i}")
    with pytest.raises(SystemExit):
        parse_args(["sim", "--robots", "0"])
    assert "--robots must be 1..64" in capsys.readouterr().err
    from bridge.fleet.sim import run_sim

    args, config = parse_args(["sim", "--robots", "2", "--start-pose", "0,0,0"])
    assert run_sim(args, config) == 2
    assert "--start-pose is for one robot" in capsys.readouterr().out
    args, config = parse_args(["sim", "--namespace-pattern", "r{i}"])
    assert run_sim(args, config) == 2
    assert "--namespace-pattern needs --robots" in capsys.readouterr().out


@pytest.mark.parametrize("count", [1, 4, 16])
def test_patrol_start_poses_are_on_the_loop_clear_of_everything(count: int) -> None:
    patrol = default_patrol()
    poses = loop_start_poses(patrol, count)
    assert len(poses) == count
    world = load_world("turtlebot3_world")
    check_start_poses(world, poses, [FOOTPRINTS["burger"]] * count, [f"r{i}" for i in range(count)])
    for x, y, _ in poses:
        assert min(math.hypot(x - wx, y - wy) for wx, wy in patrol.waypoints) < 1e-9


def test_fleet_summary_names_the_worst_robot() -> None:
    robots = {
        "a": {"rms_position_error_m": 0.02, "pose_rate_hz": 5.0, "scans_dropped": 1},
        "b": {"rms_position_error_m": 0.04, "pose_rate_hz": 4.8, "scans_dropped": 0},
    }
    assert fleet_summary(robots) == {
        "robots": 2,
        "min_pose_rate_hz": 4.8,
        "mean_pose_rate_hz": 4.9,
        "max_rms_position_error_m": 0.04,
        "scans_dropped": 1,
    }
    robots["b"]["rms_position_error_m"] = None
    assert fleet_summary(robots)["max_rms_position_error_m"] is None


def test_the_documented_site_router_config_loads(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "fleet.md").read_text()
    block = text.split("```json5\n", 1)[1].split("```", 1)[0]
    conf = tmp_path / "site-router.json5"
    conf.write_text(block)
    cfg = router_config(
        argparse.Namespace(listen=None), BridgeConfig(zenoh=ZenohSettings(config_file=conf))
    )
    rules = json.loads(cfg.get_json("downsampling"))[0]["rules"]
    assert rules == [{"key_expr": "**/pose", "freq": 1.0}]
