"""Who can reach the bridge's Zenoh session, read from the effective Zenoh configuration.

The bridge moves a robot on ``NS/cmd_vel``. Zenoh's defaults make a peer listen on every
interface (``tcp/[::]:0``) with no authentication, so anyone on the same network could drive
it. :func:`exposure` reads what the session will do (listen endpoints, user/password
authentication, mutual TLS, access control) and :func:`exposure_warning` turns an open door
into one plain sentence for the log at start-up. docs/security.md has the threat model and
the configurations the tests use (Zenoh manual: "Access Control", "User-Password
authentication", "TLS authentication").
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

__all__ = ["Exposure", "endpoint_is_local", "exposure", "exposure_warning"]

# protocols whose endpoints never leave the machine
_LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")
# protocols whose links authenticate both ends when the TLS section enables mutual TLS
_TLS_PROTOCOLS = ("tls", "quic")


@dataclass(frozen=True, slots=True)
class Exposure:
    """What the session offers to others: where it listens and how it checks who connects."""

    mode: str
    listen: tuple[str, ...]
    exposed: tuple[str, ...]  # the listen endpoints reachable from other machines
    user_password: bool  # transport/auth/usrpwd with a dictionary of allowed users
    mutual_tls: bool  # transport/link/tls/enable_mtls, for tls/quic endpoints
    access_control: bool  # access_control/enabled

    @property
    def authenticated(self) -> bool:
        """Every exposed endpoint requires credentials (a password, or a client certificate)."""
        if self.user_password:
            return True
        return self.mutual_tls and all(e.split("/", 1)[0] in _TLS_PROTOCOLS for e in self.exposed)


def endpoint_is_local(endpoint: str) -> bool:
    """True when ``PROTO/HOST:PORT`` can only be reached from this machine (loopback, sockets)."""
    proto, _, rest = endpoint.partition("/")
    if proto in _LOCAL_PROTOCOLS:
        return True
    address = rest.split("#", 1)[0].split("?", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name other than localhost: assume it resolves off the machine
        return False


def _get(cfg: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(cfg.get_json(key))
    except (zenoh.ZError, ValueError, TypeError):
        return None


def exposure(cfg: zenoh.Config) -> Exposure:
    """Read the effective listen endpoints and security settings of a Zenoh config."""
    mode = _get(cfg, "mode") or "peer"
    listen = _get(cfg, "listen/endpoints")
    if isinstance(listen, dict):  # Zenoh's default: one list per mode
        listen = listen.get(mode, [])
    endpoints: Sequence[str] = [str(e) for e in listen] if isinstance(listen, list) else []
    usrpwd = _get(cfg, "transport/auth/usrpwd") or {}
    tls = _get(cfg, "transport/link/tls") or {}
    acl = _get(cfg, "access_control") or {}
    return Exposure(
        mode=str(mode),
        listen=tuple(endpoints),
        exposed=tuple(e for e in endpoints if not endpoint_is_local(e)),
        user_password=bool(isinstance(usrpwd, dict) and usrpwd.get("dictionary_file")),
        mutual_tls=bool(isinstance(tls, dict) and tls.get("enable_mtls")),
        access_control=bool(isinstance(acl, dict) and acl.get("enabled")),
    )


def exposure_warning(cfg: zenoh.Config, *, cmd_vel: bool) -> str | None:
    """One sentence for the start-up log when anyone on the network may drive the robot, else None."""
    if not cmd_vel:
        return None
    exp = exposure(cfg)
    if not exp.exposed or exp.authenticated:
        return None
    return (
        f"Zenoh listens on {', '.join(exp.exposed)} without authentication while NS/cmd_vel is "
        "obeyed: anyone who can reach this machine can drive the robot. Listen on loopback "
        "(--zenoh-listen tcp/127.0.0.1:7447), require credentials in --zenoh-config "
        "(user/password or mutual TLS, docs/security.md), or turn motion input off (--cmd-vel off)."
    )
