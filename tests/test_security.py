"""Who may drive the robot: the start-up warning, ``--cmd-vel off``, and Zenoh's own user/password
authentication, mutual TLS and access control with the configuration files of docs/security/.

The integration tests start ``tb3-bridge sim --drive zenoh`` with a file from docs/security/ (copied
to a temporary directory, certificates made there by docs/security/make-certs.sh) and try to
move the emulated robot from other sessions: only the authenticated operator may; a viewer may
read the poses; a session without (or with wrong) credentials cannot connect at all.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from waiting import wait_for_sync

from bridge.config import ZenohSettings
from bridge.net.security import endpoint_is_local, exposure, exposure_warning
from bridge.net.zenoh_io import zenoh_config
from tests.bridge_helpers import free_port
from tests.procs import Proc

ROOT = Path(__file__).resolve().parents[1]
SECURITY = ROOT / "docs" / "security"


def _config(doc: dict[str, object]) -> zenoh.Config:
    cfg = zenoh.Config()
    for key, value in doc.items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


# -- the start-up warning ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("endpoint", "local"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/localhost:7447", True),
        ("tcp/[::1]:7447", True),
        ("udp/127.0.0.5:7447#iface=lo", True),
        ("unixsock-stream//tmp/tb3.sock", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:0", False),
        ("tls/192.168.1.10:7447", False),
        ("tcp/robot.local:7447", False),
    ],
)
def test_endpoint_is_local(endpoint: str, local: bool) -> None:
    assert endpoint_is_local(endpoint) is local


def test_zenoh_defaults_expose_the_robot_and_say_so() -> None:
    """A peer with Zenoh's defaults listens on every interface with no authentication."""
    cfg = zenoh_config(ZenohSettings())
    exp = exposure(cfg)
    assert exp.mode == "peer" and exp.exposed == ("tcp/[::]:0",) and not exp.authenticated
    warning = exposure_warning(cfg, cmd_vel=True)
    assert warning is not None and "tcp/[::]:0" in warning and "--cmd-vel off" in warning
    assert exposure_warning(cfg, cmd_vel=False) is None


@pytest.mark.parametrize(
    ("settings", "warns"),
    [
        (ZenohSettings(listen=("tcp/127.0.0.1:7447",)), False),
        (ZenohSettings(mode="client", connect=("tcp/10.0.0.1:7447",)), False),
        (ZenohSettings(listen=("tcp/0.0.0.0:7447",)), True),
        (ZenohSettings(config_file=SECURITY / "bridge-usrpwd-acl.json5"), False),
        (ZenohSettings(config_file=SECURITY / "bridge-mtls-acl.json5"), False),
        # mutual TLS does not cover a plain TCP endpoint listening beside it
        (
            ZenohSettings(
                config_file=SECURITY / "bridge-mtls-acl.json5", listen=("tcp/0.0.0.0:7447",)
            ),
            True,
        ),
    ],
)
def test_warning_only_when_anyone_could_drive(settings: ZenohSettings, warns: bool) -> None:
    assert (exposure_warning(zenoh_config(settings), cmd_vel=True) is not None) is warns


# -- the bridge with docs/security's configurations ---------------------------------------------


def _sim(workdir: Path, *args: str) -> Proc:
    """``tb3-bridge sim --drive zenoh`` in its own directory (its stderr kept)."""
    argv = [sys.executable, "-m", "bridge.cli", "sim", "--drive", "zenoh", "--duration", "90"]
    argv += ["--json", "--zenoh-multicast", "off", "--view", "off", *args]
    env = {**os.environ, "TMPDIR": str(workdir)}
    return Proc(argv, env=env, cwd=workdir, output="stderr")


class _Watcher:
    """A session that follows the robot's true yaw and counts the poses it may read."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.yaws: list[float] = []
        self.poses = 0
        self._subs = [
            session.declare_subscriber("tb3/sim/ground_truth", self._truth),
            session.declare_subscriber("tb3/pose", self._pose),
        ]

    def _truth(self, sample: zenoh.Sample) -> None:
        self.yaws.append(float(json.loads(sample.payload.to_bytes())["yaw"]))

    def _pose(self, sample: zenoh.Sample) -> None:
        self.poses += 1

    def turned_while_commanding(self, seconds: float = 1.5, enough: float = math.inf) -> float:
        """Put a 1 rad/s turn every 0.1 s for ``seconds`` (or until the robot turned ``enough``);
        the yaw travelled meanwhile (rad)."""
        start = len(self.yaws)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and self._turned(start) < enough:
            self.session.put("tb3/cmd_vel", json.dumps({"linear": 0.0, "angular": 1.0}))
            time.sleep(0.1)
        time.sleep(0.3)
        return self._turned(start)

    def _turned(self, start: int) -> float:
        seen = self.yaws[start:]
        return sum(
            abs(math.remainder(b - a, math.tau)) for a, b in zip(seen, seen[1:], strict=False)
        )

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def _wait_listening(sim: Proc, endpoint: str, timeout: float = 60.0) -> None:
    """Until the sim's Zenoh session accepts TCP connections on the endpoint's port."""
    port = int(endpoint.rsplit(":", 1)[1])

    def listening() -> bool:
        assert sim.running(), sim.output(20)
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    wait_for_sync(listening, timeout, f"the sim to listen on {endpoint}")


def _client(config_file: Path, endpoint: str) -> zenoh.Session:
    """Open a client from docs/security/ aimed at ``endpoint``; fail fast when refused."""
    cfg = zenoh.Config.from_file(str(config_file))
    # the file's certificate paths are relative to its folder (where a user would run it from)
    tls = json.loads(cfg.get_json("transport/link/tls"))
    for key in ("root_ca_certificate", "connect_private_key", "connect_certificate"):
        if tls.get(key):
            path = json.dumps(str(config_file.parent / tls[key]))
            cfg.insert_json5(f"transport/link/tls/{key}", path)
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("connect/timeout_ms", "10000")  # a TLS handshake on a loaded machine
    cfg.insert_json5("connect/exit_on_failure", "true")
    return zenoh.open(cfg)


@pytest.fixture
def secured_dir(tmp_path: Path) -> Iterator[Path]:
    for f in SECURITY.iterdir():
        shutil.copy(f, tmp_path / f.name)
    yield tmp_path


def _check_access(sim: Proc, endpoint: str, operator: Path, viewer: Path | None) -> None:
    """The viewer reads poses but cannot turn the robot; the operator can."""
    _wait_listening(sim, endpoint)
    if viewer is not None:
        with _client(viewer, endpoint) as session:
            watch = _Watcher(session)
            wait_for_sync(
                lambda: watch.poses >= 3 and len(watch.yaws) >= 10, 60, "poses for the viewer"
            )
            assert watch.turned_while_commanding() < 0.02, "a viewer moved the robot"
            watch.close()
    with _client(operator, endpoint) as session:
        watch = _Watcher(session)
        wait_for_sync(
            lambda: watch.poses >= 3 and len(watch.yaws) >= 10, 60, "poses for the operator"
        )
        # a loaded machine may keep the wheel source busy for a moment: the operator's commands
        # are obeyed as soon as it takes commands again (a refusal is counted, never queued)
        turned = watch.turned_while_commanding(seconds=8.0, enough=0.6)
        assert turned > 0.5, "the operator could not turn the robot"
        watch.close()
    assert sim.running(), sim.output(20)


@pytest.mark.timeout(150)
def test_user_password_and_acl_only_the_operator_drives(secured_dir: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = _sim(secured_dir, "--zenoh-config", "bridge-usrpwd-acl.json5", "--zenoh-listen", endpoint)
    try:
        _check_access(
            sim,
            endpoint,
            secured_dir / "client-operator.json5",
            secured_dir / "client-viewer.json5",
        )
        # no credentials, or a wrong password: the session is refused before any message
        for doc in ({}, {"transport/auth/usrpwd": {"user": "operator", "password": "guess"}}):
            cfg = _config({
                "mode": "peer", "connect/endpoints": [endpoint], "connect/timeout_ms": 2000,
                "connect/exit_on_failure": True, "scouting/multicast/enabled": False, **doc,
            })  # fmt: skip
            with pytest.raises(zenoh.ZError):
                zenoh.open(cfg).close()
    finally:
        sim.stop()
    assert not any("without authentication" in line for line in sim.lines)


@pytest.mark.timeout(150)
def test_mutual_tls_and_acl_only_the_operator_drives(secured_dir: Path) -> None:
    if shutil.which("openssl") is None:
        pytest.skip(
            "needs the openssl command to make the test certificates (apt-get install openssl)"
        )
    subprocess.run(
        ["bash", str(secured_dir / "make-certs.sh"), str(secured_dir)], check=True, timeout=60
    )
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    sim = _sim(secured_dir, "--zenoh-config", "bridge-mtls-acl.json5", "--zenoh-listen", endpoint)
    try:
        viewer = secured_dir / "client-viewer-tls.json5"
        viewer.write_text(
            (secured_dir / "client-operator-tls.json5").read_text().replace("operator.", "viewer.")
        )
        _check_access(sim, endpoint, secured_dir / "client-operator-tls.json5", viewer)
        refused = [
            # TLS without a client certificate
            {"connect/endpoints": [endpoint], "transport/link/tls": {"root_ca_certificate": str(secured_dir / "ca.pem")}},
            # plain TCP to the TLS port
            {"connect/endpoints": [f"tcp/127.0.0.1:{port}"]},
        ]  # fmt: skip
        for doc in refused:
            cfg = _config({
                "mode": "peer", "connect/timeout_ms": 2000, "connect/exit_on_failure": True,
                "scouting/multicast/enabled": False, **doc,
            })  # fmt: skip
            with pytest.raises(zenoh.ZError):
                zenoh.open(cfg).close()
    finally:
        sim.stop()


@pytest.mark.timeout(120)
def test_cmd_vel_off_refuses_every_motion_command(tmp_path: Path) -> None:
    """``--cmd-vel off``: a put on NS/cmd_vel never moves the robot and is counted as refused."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = _sim(tmp_path, "--cmd-vel", "off", "--zenoh-listen", endpoint)
    try:
        _wait_listening(sim, endpoint)
        cfg = _config({
            "mode": "peer", "connect/endpoints": [endpoint], "scouting/multicast/enabled": False,
        })  # fmt: skip
        with zenoh.open(cfg) as session:
            status: list[dict[str, object]] = []
            sub = session.declare_subscriber(
                "tb3/status", lambda s: status.append(json.loads(s.payload.to_bytes()))
            )
            watch = _Watcher(session)
            wait_for_sync(lambda: watch.poses >= 3 and len(watch.yaws) >= 10, 60, "poses")
            assert watch.turned_while_commanding() < 0.02
            wait_for_sync(
                lambda: bool(status) and _disabled(status[-1]) >= 10, 5, "refusals counted"
            )
            watch.close()
            sub.undeclare()
    finally:
        sim.stop()


def _disabled(status: dict[str, object]) -> int:
    zenoh_status = status.get("zenoh") or {}
    inbound = zenoh_status.get("inbound", {}) if isinstance(zenoh_status, dict) else {}
    cmd = inbound.get("cmd_vel", {}) if isinstance(inbound, dict) else {}
    rejected = cmd.get("rejected", {}) if isinstance(cmd, dict) else {}
    return int(rejected.get("disabled", 0)) if isinstance(rejected, dict) else 0
