"""Command-line flags as rows of a table, for the flag functions of bridge/cli_options.py,
bridge/fleet/arguments.py and bridge/offline/arguments.py.

A row (:class:`Flag`) says which flag it is, what follows it on the command line (its
*kind*), where its value lands (``dest``: a :class:`~bridge.config.BridgeConfig` field's
dotted name, or a plain name a command's ``main`` reads) and its help line. What argparse
needs for each kind of value (metavar, type, action) is written once, here::

    add_flags(p, "devices", [
        Flag("--opencr", PORT, "devices.opencr", "OpenCR serial port"),
        Flag("--opencr-baud", BAUD, "devices.opencr_baud", "(default: 1000000)"),
    ])

Like the flag functions, this module imports nothing but argparse (``tb3-bridge --help``
builds every command's parser).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "BAUD",
    "COUNT",
    "ENDPOINTS",
    "ON_OFF",
    "PORT",
    "SECONDS",
    "SWITCH",
    "Flag",
    "add_flags",
    "choice",
    "path",
    "value",
]

Kind = Mapping[str, Any]  # add_argument's keywords that every flag of one kind shares


def value(metavar: str, type: Callable[[str], Any] | None = None) -> Kind:
    """A flag followed by one value, shown as ``metavar`` and converted by ``type``."""
    return {"metavar": metavar} if type is None else {"metavar": metavar, "type": type}


def path(metavar: str) -> Kind:
    """A flag followed by a file or directory name."""
    return value(metavar, Path)


def choice(choices: Sequence[str]) -> Kind:
    """A flag followed by one of ``choices``."""
    return {"choices": tuple(choices)}


PORT = value("PORT")  # a serial port
BAUD = value("BAUD", int)
SECONDS = value("S", float)
COUNT = value("N", int)
ON_OFF = choice(("on", "off"))
ENDPOINTS = {"metavar": "ENDPOINT", "action": "append"}  # a Zenoh endpoint, repeatable
SWITCH = {"action": "store_const", "const": True}  # given: True; not given: the config's value


@dataclass(frozen=True, slots=True)
class Flag:
    """One flag: ``add_argument(name, dest=dest, help=help, **kind, **extra)``.

    ``dest`` None: argparse's own (``--max-gap`` → ``max_gap``); ``extra``: what only this
    flag has (a ``default``, ``required``, ``nargs`` and ``const``...)."""

    name: str
    kind: Kind
    dest: str | None
    help: str
    extra: Mapping[str, Any] = field(default_factory=dict)


def add_flags(
    parser: argparse.ArgumentParser, title: str | None, flags: Iterable[Flag]
) -> argparse._ActionsContainer:
    """Add ``flags`` to ``parser``, in a help group called ``title`` (None: the parser's own
    options); the group (or parser), for a caller that adds more."""
    target: argparse._ActionsContainer = (
        parser if title is None else parser.add_argument_group(title)
    )
    for f in flags:
        kwargs: dict[str, Any] = {**f.kind, **f.extra, "help": f.help}
        if f.dest is not None:
            kwargs["dest"] = f.dest
        target.add_argument(f.name, **kwargs)
    return target
