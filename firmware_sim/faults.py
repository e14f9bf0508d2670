"""Scheduled faults: the emulated robot's devices failing now and then, on a seeded timetable.

``--faults`` takes two sorts of items (docs/firmware_sim.md, "Faults"). The per-reply ones
(``drop=N``, ``corrupt=N``, ...) damage every N-th DYNAMIXEL reply (firmware_sim.dxl_slave).
The scheduled ones are windows of time, ``KIND=EVERY[:FOR]`` in seconds:

    lidar_stall=120:3      the lidar stops sending for 3 s, about every 120 s
    lidar_corrupt=90:2     for 2 s every lidar packet/frame has one byte flipped
    unplug=180:3           a serial device's link (a seeded pick of opencr / lidar / motors)
                           disappears for 3 s, then comes back on a new PTY
    reboot=300:2           the OpenCR resets: link gone for 2 s (its boot), then a fresh board
                           (millis from 0, heartbeat and cmd_vel forgotten, torque switched on)
    bus_off=240:1          the CAN node goes bus-off: sends nothing for 1 s, then recovers
    slow_lidar=200:10      the LDS-01 slows to 250 rpm for 10 s
    time_jump=260:5        the devices' clocks step by 5 s (seeded sign): OpenCR millis, LDS-02
                           timestamps; a step has no duration

``after=S`` holds every scheduled fault back for the first S seconds (a soak lets its bridge
start and converge first). Windows never overlap: one scheduler runs them one after another,
``gap=S`` apart (default ``GAP_S``), so a soak can tell which fault a lost pose belongs to. Each kind's first window comes after a seeded fraction of
its period, then about every period (±10 %, seeded). Every window start and end is logged
(:class:`FaultLog`: a list, and JSON lines in a file when given).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, TextIO

import numpy as np

__all__ = [
    "SCHEDULED_KINDS",
    "FaultLog",
    "FaultPlan",
    "FaultScheduler",
    "ScheduledFault",
    "split_faults",
]

# kind -> default FOR (seconds; for time_jump the step size)
SCHEDULED_KINDS: dict[str, float] = {
    "lidar_stall": 3.0,
    "lidar_corrupt": 2.0,
    "unplug": 3.0,
    "reboot": 2.0,
    "bus_off": 1.0,
    "slow_lidar": 10.0,
    "time_jump": 5.0,
}
SLOW_LIDAR_RPM = 250.0
GAP_S = 5.0  # quiet time between two windows (recovery belongs to the window before)


@dataclass(frozen=True)
class ScheduledFault:
    kind: str
    every_s: float
    for_s: float


class FaultPlan(NamedTuple):
    reply: str  # the per-reply items, for FaultSpec.parse
    scheduled: tuple[ScheduledFault, ...]
    after_s: float = 0.0
    gap_s: float = GAP_S


def split_faults(text: str | None) -> FaultPlan:
    """``--faults`` text -> the per-reply items for FaultSpec, the scheduled faults, after, gap.

    ValueError on a scheduled item that is malformed; the per-reply part is left to
    ``FaultSpec.parse`` (which raises on what it does not know).
    """
    if not text:
        return FaultPlan("", ())
    times = {"after": 0.0, "gap": GAP_S}
    rest: list[str] = []
    scheduled: list[ScheduledFault] = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        key, sep, value = part.partition("=")
        if key in times:
            times[key] = _seconds(part, value)
            continue
        if key not in SCHEDULED_KINDS:
            rest.append(part)
            continue
        scheduled.append(_parse_scheduled(key, value if sep else ""))
    kinds = [f.kind for f in scheduled]
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"faults {text!r}: a scheduled kind is given twice")
    return FaultPlan(",".join(rest), tuple(scheduled), times["after"], times["gap"])


def _seconds(part: str, value: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise ValueError(f"bad fault {part!r}: expected SECONDS") from None
    if not 0 <= v < 1e6:
        raise ValueError(f"bad fault {part!r}: must be >= 0 s")
    return v


def _parse_scheduled(kind: str, value: str) -> ScheduledFault:
    every, _, for_ = value.partition(":")
    try:
        every_s = float(every)
        for_s = float(for_) if for_ else SCHEDULED_KINDS[kind]
    except ValueError:
        raise ValueError(
            f"bad fault {kind}={value!r}: expected {kind}=EVERY[:FOR] in seconds"
        ) from None
    if not (every_s > 0 and np.isfinite(every_s)) or not (0 < for_s < 1e6):
        raise ValueError(f"bad fault {kind}={value!r}: EVERY and FOR must be > 0")
    if kind != "time_jump" and for_s >= every_s:
        raise ValueError(f"bad fault {kind}={value!r}: FOR must be shorter than EVERY")
    return ScheduledFault(kind, every_s, for_s)


class FaultLog:
    """Start and end of every fault window: ``events`` in memory, JSON lines in ``path``."""

    def __init__(self, path: Path | None = None, clock: Callable[[], float] = time.time) -> None:
        self.events: list[dict[str, Any]] = []
        self.clock = clock
        self._file: TextIO | None = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = path.open("a", encoding="utf-8")

    def write(self, kind: str, event: str, **detail: Any) -> dict[str, Any]:
        row = {"t": round(self.clock(), 4), "fault": kind, "event": event, **detail}
        self.events.append(row)
        if self._file is not None:
            self._file.write(json.dumps(row, separators=(",", ":")) + "\n")
            self._file.flush()
        return row

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class FaultScheduler:
    """Runs the scheduled faults against an emulated robot (firmware_sim.emulator).

    ``actions`` maps each kind to ``start(rng) -> detail dict`` and ``end(detail)``; the
    emulator supplies them (it knows its devices). ``run()`` is the task.
    """

    def __init__(
        self,
        faults: tuple[ScheduledFault, ...],
        actions: dict[str, tuple[Callable[..., dict[str, Any]], Callable[[dict[str, Any]], Any]]],
        log: FaultLog,
        *,
        seed: int = 0,
        after_s: float = 0.0,
        gap_s: float = GAP_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        missing = [f.kind for f in faults if f.kind not in actions]
        if missing:
            raise ValueError(f"faults {', '.join(missing)}: no such device in this emulator")
        self.faults = faults
        self.actions = actions
        self.log = log
        self.gap_s = gap_s
        self.after_s = after_s
        self.clock = clock
        self.rng = np.random.default_rng([seed, 0xFA17])
        self.counts: dict[str, int] = {f.kind: 0 for f in faults}
        self.active: str | None = None

    async def run(self) -> None:
        await asyncio.sleep(self.after_s)
        start = self.clock()
        due = {f.kind: start + f.every_s * float(self.rng.uniform(0.3, 1.0)) for f in self.faults}
        by_kind = {f.kind: f for f in self.faults}
        free_at = start
        while True:
            kind = min(due, key=lambda k: due[k])
            await asyncio.sleep(max(0.0, max(due[kind], free_at) - self.clock()))
            fault = by_kind[kind]
            await self._window(fault)
            free_at = self.clock() + self.gap_s
            due[kind] += fault.every_s * float(self.rng.uniform(0.9, 1.1))

    async def inject(self, kind: str, for_s: float | None = None) -> None:
        """One window of ``kind`` now (logged and counted as the timetable's are), for tests."""
        fault = next(f for f in self.faults if f.kind == kind)
        await self._window(
            ScheduledFault(kind, fault.every_s, fault.for_s if for_s is None else for_s)
        )

    async def _window(self, fault: ScheduledFault) -> None:
        begin, end = self.actions[fault.kind]
        self.counts[fault.kind] += 1
        n = self.counts[fault.kind]
        self.active = fault.kind
        detail = begin(self.rng, fault.for_s)
        self.log.write(fault.kind, "start", n=n, **detail)
        try:
            if fault.kind != "time_jump":
                await asyncio.sleep(fault.for_s)
        finally:
            result = end(detail)
            if asyncio.iscoroutine(result):
                await result
            self.active = None
            self.log.write(fault.kind, "end", n=n, **detail)


# -- what each kind does to an emulated robot ------------------------------------------------
NEEDS = {
    "lidar_stall": {"lidar"},
    "lidar_corrupt": {"lidar"},
    "slow_lidar": {"lidar"},
    "unplug": {"opencr", "lidar", "motors"},
    "reboot": {"opencr"},
    "bus_off": {"can"},
    "time_jump": {"opencr", "lidar"},
}


def check_devices(faults: tuple[ScheduledFault, ...], devices: set[str], lidar: str) -> None:
    """ValueError when a scheduled kind has no device to act on (before anything starts)."""
    for f in faults:
        usable = NEEDS[f.kind] & devices
        if f.kind == "slow_lidar" and lidar != "lds01":
            usable = set()  # the LDS-02 has no rpm to slow down
        if f.kind == "time_jump" and lidar != "lds02":
            usable -= {"lidar"}  # the LDS-01 sends no timestamps
        if not usable:
            raise ValueError(
                f"fault {f.kind}: the emulator has no device it acts on "
                f"({' or '.join(sorted(NEEDS[f.kind]))}{', LDS-01' if f.kind == 'slow_lidar' else ''})"
            )


Action = tuple[Callable[..., dict[str, Any]], Callable[[dict[str, Any]], Any]]


def emulator_actions(emu: Any) -> dict[str, Action]:
    """The kinds an :class:`~firmware_sim.emulator.EmulatedRobot` can suffer, given its devices
    (each action looks its device up when it runs: a rebooted OpenCR is a new object)."""
    dev = emu.devices
    out: dict[str, Action] = {}
    if "lidar" in dev:
        out["lidar_stall"] = (lambda rng, for_s: _stall(dev["lidar"]), lambda d: _resume(dev, d))
        out["lidar_corrupt"] = (
            lambda rng, for_s: _corrupt_on(dev["lidar"], rng),
            lambda d: setattr(dev["lidar"], "damage", None),
        )
        if hasattr(dev["lidar"], "rpm"):
            out["slow_lidar"] = (lambda rng, for_s: _slow(dev["lidar"]), lambda d: _unslow(dev, d))
    serial = [name for name in ("opencr", "lidar", "motors") if name in dev]
    if serial:
        out["unplug"] = (
            lambda rng, for_s: _unplug(emu, serial, rng),
            lambda d: emu.plug(d["device"]),
        )
    if "opencr" in dev:
        out["reboot"] = (lambda rng, for_s: _power_off(emu), lambda d: _boot(emu))
    if "can" in dev:
        out["bus_off"] = (
            lambda rng, for_s: _silence(dev["can"], True),
            lambda d: _silence(dev["can"], False),
        )
    if "opencr" in dev or hasattr(dev.get("lidar"), "_power_on_t"):
        out["time_jump"] = (lambda rng, for_s: _jump(dev, rng, for_s), lambda d: None)
    return out


def _stall(lidar: Any) -> dict[str, Any]:
    streaming = bool(lidar.streaming)
    lidar.halt()
    return {"device": "lidar", "was_streaming": streaming}


def _resume(dev: dict[str, Any], detail: dict[str, Any]) -> None:
    if detail["was_streaming"]:
        dev["lidar"].resume()


def _corrupt_on(lidar: Any, rng: np.random.Generator) -> dict[str, Any]:
    def flip_one(unit: bytes) -> bytes:
        if not unit:
            return unit
        i = int(rng.integers(0, len(unit)))
        damaged = bytearray(unit)
        damaged[i] ^= 1 << int(rng.integers(0, 8))
        return bytes(damaged)

    lidar.damage = flip_one
    return {"device": "lidar"}


def _slow(lidar: Any) -> dict[str, Any]:
    old = float(lidar.rpm)
    lidar.rpm = SLOW_LIDAR_RPM
    return {"device": "lidar", "rpm": SLOW_LIDAR_RPM, "was_rpm": old}


def _unslow(dev: dict[str, Any], detail: dict[str, Any]) -> None:
    dev["lidar"].rpm = detail["was_rpm"]


def _unplug(emu: Any, names: list[str], rng: np.random.Generator) -> dict[str, Any]:
    name = names[int(rng.integers(0, len(names)))]
    emu.unplug(name)
    return {"device": name}


def _power_off(emu: Any) -> dict[str, Any]:
    """The board resets: its USB link goes, and its DYNAMIXEL power drops — the motors' RAM
    back to its defaults, of which torque off and goal velocity 0 are what moves the robot: the
    wheels stop at once and stand until a board drives them again. (The robot used to keep its
    last wheel speeds through the whole window: a reboot while turning turned it by radians
    that no encoder delta reported — the driver rightly drops the delta across a reboot, since
    a real board's motors restart their count — and MCL lost its pose.)"""
    emu.devices["opencr"].close()
    for motor in emu.wheel_motors.motors.values():
        motor.set("torque_enable", 0)
        motor.set("goal_velocity", 0)
    emu.wheel_motors.update(changed=True)  # applies now: shafts at 0, the robot stands
    return {"device": "opencr"}


def _boot(emu: Any) -> None:
    board = emu.new_opencr()
    emu.devices["opencr"] = board
    board.start()


def _silence(can: Any, silent: bool) -> dict[str, Any]:
    can.silent = silent
    return {"device": "can"}


def _jump(dev: dict[str, Any], rng: np.random.Generator, step_s: float) -> dict[str, Any]:
    step = step_s if rng.random() < 0.5 else -step_s
    touched = []
    if "opencr" in dev:
        dev["opencr"].boot_time -= step  # millis = (now - boot_time) * 1000 steps by +step
        touched.append("opencr")
    lidar = dev.get("lidar")
    if lidar is not None and hasattr(lidar, "_power_on_t"):
        lidar._power_on_t -= step  # the LDS-02's frame timestamps step too
        touched.append("lidar")
    return {"device": ",".join(touched), "step_s": step}
