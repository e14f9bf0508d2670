"""The wheel sources that speak DYNAMIXEL Protocol 2.0: the OpenCR board and the XL430 motors.

Both talk to their device through one :class:`~drivers.dynamixel.client.DynamixelClient`
(opened on the serial port by ``client_factory``) and share, on top of the supervised life
of drivers/wheels/supervised.py: the TB3 model, the velocity command (clamp + 0.5 s deadman,
drivers/velocity.py), wheel odometry, and one way to make a request (:meth:`_call`) that
counts timeouts, garbage and ERR replies instead of raising them.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypedDict, TypeVar

from drivers.dynamixel.errors import DeviceTimeoutError, DynamixelError, ProtocolError, StatusError
from drivers.odometry import DiffDriveOdometry
from drivers.samples import OdometrySample
from drivers.serial_io import SerialLinkError, TapFactory
from drivers.tb3_models import MODELS, TB3Model, model_by_name
from drivers.velocity import VelocityCommand
from drivers.wheels.source import WheelSample
from drivers.wheels.supervised import SupervisedDevice, SupervisionCounters

__all__ = [
    "ClientFactory",
    "DynamixelClientAPI",
    "DynamixelCounters",
    "DynamixelWheelSource",
    "default_client_factory",
]

T = TypeVar("T")


class DynamixelClientAPI(Protocol):
    """What a wheel source needs of a DYNAMIXEL client (drivers.dynamixel.client)."""

    async def ping(self, id: int) -> Any: ...
    async def read(self, id: int, address: int, length: int) -> bytes: ...
    async def write(self, id: int, address: int, data: bytes) -> None: ...
    async def sync_read(
        self, address: int, length: int, ids: Iterable[int]
    ) -> dict[int, bytes]: ...
    async def sync_write(
        self, address: int, length: int, data_by_id: Mapping[int, bytes]
    ) -> None: ...
    async def close(self) -> None: ...


ClientFactory = Callable[[str, int], Awaitable[DynamixelClientAPI]]


async def default_client_factory(
    path: str, baudrate: int, *, tap: TapFactory | None = None
) -> DynamixelClientAPI:
    """Open the project's DYNAMIXEL client on ``path`` (``tap``: drivers/serial_io.py).

    ``functools.partial(default_client_factory, tap=...)`` is the factory that records a port."""
    from drivers.dynamixel.client import DynamixelClient  # the port layer, only when used

    client: DynamixelClientAPI = await DynamixelClient.open(path, baudrate, tap=tap)
    return client


@dataclass(slots=True)
class DynamixelCounters(SupervisionCounters):
    """The supervision counters, and the requests' outcomes."""

    transactions: int = 0  # requests answered correctly
    timeouts: int = 0  # requests without a reply (after the client's retries)
    protocol_errors: int = 0  # garbage / unexpected replies
    status_errors: int = 0  # replies with a non-zero ERR byte


SampleT = TypeVar("SampleT", bound=WheelSample)


class DynamixelOptions(TypedDict, Generic[SampleT], total=False):
    """What every DYNAMIXEL wheel source takes besides its port and its own settings (the
    defaults are :class:`DynamixelWheelSource`'s; the last four: SupervisedDevice's)."""

    baudrate: int
    model: str | None  # None: read from the device (address 2)
    on_odometry: Callable[[OdometrySample], None] | None
    on_sample: Callable[[SampleT], None] | None
    clock: Callable[[], float]
    client_factory: ClientFactory | None
    backoff_initial_s: float
    backoff_max_s: float
    silence_timeout_s: float
    stall_after_s: float


class DynamixelWheelSource(SupervisedDevice[DynamixelClientAPI], Generic[SampleT]):
    """A DYNAMIXEL device as a wheel source: model, velocity command in, samples out."""

    lost_errors = (SerialLinkError, DynamixelError, OSError)

    def __init__(
        self,
        path: str,
        *,
        baudrate: int = 1_000_000,
        model: str | None = None,
        on_odometry: Callable[[OdometrySample], None] | None = None,
        on_sample: Callable[[SampleT], None] | None = None,
        clock: Callable[[], float] = time.time,
        client_factory: ClientFactory | None = None,
        **supervision: float,
    ) -> None:
        self.counters: DynamixelCounters
        super().__init__(str(path), counters=DynamixelCounters(), **supervision)
        self.path = str(path)
        self.baudrate = baudrate
        self._client_factory = client_factory or default_client_factory
        self._client: DynamixelClientAPI | None = None
        self._client_totals: dict[str, int] = {}  # client counters of the finished sessions
        self.model: TB3Model | None = model_by_name(model) if model is not None else None
        self._model_override = self.model is not None
        self.on_odometry = on_odometry
        self.on_sample = on_sample
        self._clock = clock
        # Until the model is known (read at connection), clamp to the widest of all models.
        models = [self.model] if self.model else list(MODELS.values())
        self._command = VelocityCommand(
            max(m.max_linear_m_s for m in models),
            max(m.max_angular_rad_s for m in models),
            clock=clock,
        )
        self._odometry: DiffDriveOdometry | None = None
        self.latest: SampleT | None = None

    def set_velocity(self, v: float, w: float) -> None:
        """Command body velocity (m/s, rad/s): clamped to the model, zero after 0.5 s."""
        self._command.set(v, w)
        self._wake()

    # -- connection ---------------------------------------------------------------------------
    async def _open(self) -> DynamixelClientAPI:
        client = await self._client_factory(self.path, self.baudrate)
        self._client = client
        return client

    async def _close(self, conn: DynamixelClientAPI) -> None:
        self._client = None
        self._client_totals = _add_counts(self._client_totals, _client_counts(conn))
        await conn.close()

    def _model_known(self, *, use_imu: bool = False) -> None:
        """Called by ``_connected`` once ``self.model`` is set: the model's limits and
        wheels apply from now on (the odometry is kept across reconnections)."""
        assert self.model is not None
        self._command.max_linear = self.model.max_linear_m_s
        self._command.max_angular = self.model.max_angular_rad_s
        if self._odometry is None:
            self._odometry = DiffDriveOdometry(
                self.model.wheel_radius_m, self.model.wheel_separation_m, use_imu=use_imu
            )

    def _publish(self, sample: SampleT) -> None:
        """Keep ``sample`` as the latest and hand it (and its odometry) to the callbacks."""
        self.latest = sample
        self._sample_delivered()
        self._deliver(self.on_sample, sample)
        self._deliver(self.on_odometry, sample.odometry)

    async def _call(self, op: Awaitable[T], *, alive: bool = True) -> tuple[bool, T | None]:
        """Await one request: (True, result), or (False, None) after a recoverable error.

        Timeouts, garbage and ERR replies are counted, not raised (a failed read keeps the
        last sample, as turtlebot3_node keeps its cache); port loss and silence raise.
        ``alive``: a correct answer proves the device is there (a sync write gets no reply,
        so it proves nothing).
        """
        try:
            result = await op
        except DeviceTimeoutError as exc:
            self.counters.timeouts += 1
            self._note_error(exc)
        except StatusError as exc:
            self.counters.status_errors += 1
            self._note_error(exc)
        except ProtocolError as exc:
            self.counters.protocol_errors += 1
            self._note_error(exc)
        else:
            if alive:
                self.counters.transactions += 1
                self._alive()
            return True, result
        self._watch()
        return False, None

    def link_counters(self) -> dict[str, int]:
        """The DYNAMIXEL client's counters (retries, crc_errors, garbage_bytes, ...) summed
        over every session so far."""
        client = self._client
        current = _client_counts(client) if client is not None else {}
        return _add_counts(self._client_totals, current)

    def status(self) -> dict[str, Any]:
        """Health (drivers.wheels.source.STATUS_KEYS), the port, the serial link's counters."""
        return {
            "port": self.path,
            "model": self.model.name if self.model else None,
            "command": self._command.current(),
            **super().status(),
            "link": self.link_counters(),
        }


def _client_counts(client: object) -> dict[str, int]:
    """Flat integer counters of a client that has ``counters.as_dict()`` (else empty)."""
    counters = getattr(client, "counters", None)
    as_dict = getattr(counters, "as_dict", None)
    if as_dict is None:
        return {}
    flat: dict[str, int] = {}
    for key, value in as_dict().items():
        if isinstance(value, dict):
            for inner, n in value.items():
                if isinstance(n, int):
                    flat[inner] = flat.get(inner, 0) + n
        elif isinstance(value, int):
            flat.setdefault(key, value)
    return flat


def _add_counts(a: Mapping[str, int], b: Mapping[str, int]) -> dict[str, int]:
    out = dict(a)
    for key, value in b.items():
        out[key] = out.get(key, 0) + value
    return out
