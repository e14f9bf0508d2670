"""Errors of the DYNAMIXEL Protocol 2.0 layer (one root; each class says whose fault it is).

- :class:`ProtocolError`: the device (or the wire) sent something we cannot use. Recoverable;
  decoders count these instead of raising where they can.
- :class:`DeviceTimeoutError`: nobody answered in time.
- :class:`StatusError`: the device answered, and its status ERR byte reports a failure
  (docs/protocols/dynamixel.md §6).

Being called wrongly (an ID out of range, data of the wrong size) is a ``ValueError``, not one of
these. Port problems (missing, busy, permission) are ``drivers.serial_io`` errors, passed through.
"""

from __future__ import annotations

__all__ = [
    "ALERT_BIT",
    "STATUS_ERROR_NAMES",
    "DeviceTimeoutError",
    "DynamixelError",
    "ProtocolError",
    "StatusError",
]

# The ERR byte (docs/protocols/dynamixel.md §6): bit 7 is the hardware Alert, bits 6-0 the error.
ALERT_BIT = 0x80
STATUS_ERROR_NAMES: dict[int, str] = {
    1: "Result Fail",
    2: "Instruction Error",
    3: "CRC Error",
    4: "Data Range Error",
    5: "Data Length Error",
    6: "Data Limit Error",
    7: "Access Error",
}
_STATUS_ERROR_HINTS: dict[int, str] = {
    1: "the instruction could not be processed",
    2: "undefined instruction, or Action with nothing registered",
    3: "the device saw a bad CRC",
    4: "value out of range",
    5: "fewer bytes than the item's size",
    6: "value beyond the item's limit",
    7: "read-only/undefined address, or EEPROM written with torque on",
}


class DynamixelError(Exception):
    """Root of every DYNAMIXEL error."""


class ProtocolError(DynamixelError):
    """The device sent garbage or a reply that does not fit the request (recoverable)."""


class DeviceTimeoutError(DynamixelError):
    """No valid reply arrived in time.

    ``id`` is the device that stayed silent (``None`` for a group request), ``port`` the serial
    port path, ``timeout_s`` the per-attempt timeout and ``attempts`` how many times it was sent.
    """

    def __init__(
        self,
        message: str,
        *,
        id: int | None = None,
        port: str | None = None,
        timeout_s: float | None = None,
        attempts: int = 1,
    ) -> None:
        super().__init__(message)
        self.id = id
        self.port = port
        self.timeout_s = timeout_s
        self.attempts = attempts


class StatusError(DynamixelError):
    """A status packet whose ERR byte reports a problem (docs/protocols/dynamixel.md §6).

    ``alert`` is bit 7 (a hardware fault: read Hardware Error Status, address 70), ``code`` the
    error number (1..7; 0 when only the alert bit is set), ``name`` its name in the e-manual.
    """

    def __init__(self, error_byte: int, *, id: int | None = None) -> None:
        if not 0 <= error_byte <= 0xFF:
            raise ValueError(f"status error byte must be 0..255, got {error_byte}")
        self.error_byte = error_byte
        self.alert = bool(error_byte & ALERT_BIT)
        self.code = error_byte & 0x7F
        self.id = id
        if self.code == 0:
            self.name = "Hardware Alert"
            hint = "hardware fault, see Hardware Error Status (address 70)"
        else:
            self.name = STATUS_ERROR_NAMES.get(self.code, f"Unknown Error {self.code}")
            hint = _STATUS_ERROR_HINTS.get(self.code, "not listed in the e-manual")
            if self.alert:
                hint += "; hardware alert also set (address 70)"
        who = f"device {id}" if id is not None else "device"
        super().__init__(f"{who}: {self.name} (ERR 0x{error_byte:02X}: {hint})")
