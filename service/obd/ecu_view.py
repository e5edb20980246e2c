"""What the OBD handlers read: the live values, the DTC memory and the ECU's identity.

The handlers never change the view; service 04 alone acts, through the ``clear_diagnostics``
callable the runtime supplies (it clears the DTC memory and persists it). Handlers run in the
OBD server's threads while samples update the memory in another, so the runtime passes either
a copy (:meth:`DtcMemory.copy`) or holds its lock for the duration of :func:`service.obd.handle`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcMemory

__all__ = ["EcuIdentity", "EcuView", "DEFAULT_VIN", "DEFAULT_ECU_NAME", "NOT_OBD_COMPLIANT"]

DEFAULT_VIN = "WFD0APFD000000001"
DEFAULT_ECU_NAME = "ECM-AirPathFDI"
NOT_OBD_COMPLIANT = 0x05
"""PID 0x1C value 5, "Not OBD compliant": the honest answer of an uncertified research ECU."""

_VIN_FORBIDDEN = set("IOQ")


@dataclass(frozen=True)
class EcuIdentity:
    """Mode 09 and PID 0x1C answers; validated, errors name the field."""

    vin: str = DEFAULT_VIN
    ecu_name: str = DEFAULT_ECU_NAME
    """``ACRONYM-Name``: 1-4 characters, '-', 1-15 characters (J1979 InfoType 0x0A)."""
    obd_standard: int = NOT_OBD_COMPLIANT

    def __post_init__(self) -> None:
        vin = self.vin
        if len(vin) != 17 or not vin.isascii() or not vin.isalnum() or vin != vin.upper():
            raise ValueError(f"vin {vin!r}: a VIN is 17 upper-case letters and digits")
        if _VIN_FORBIDDEN & set(vin):
            raise ValueError(f"vin {vin!r}: a VIN never contains I, O or Q")
        acronym, dash, name = self.ecu_name.partition("-")
        if (
            not self.ecu_name.isascii()
            or not self.ecu_name.isprintable()
            or not dash
            or not 1 <= len(acronym) <= 4
            or not 1 <= len(name) <= 15
        ):
            raise ValueError(
                f"ecu_name {self.ecu_name!r}: expected ACRONYM-Name, 1-4 and 1-15 printable "
                "ASCII characters"
            )
        if isinstance(self.obd_standard, bool) or not 1 <= self.obd_standard <= 0xFA:
            raise ValueError(f"obd_standard {self.obd_standard!r}: a J1979 PID 0x1C value 1-250")

    def ecu_name_bytes(self) -> bytes:
        """The 20 bytes of InfoType 0x0A: acronym NUL-padded to 4, '-', name NUL-padded to 15."""
        acronym, _, name = self.ecu_name.partition("-")
        return (
            acronym.encode("ascii").ljust(4, b"\0") + b"-" + name.encode("ascii").ljust(15, b"\0")
        )


@dataclass(frozen=True)
class EcuView:
    """One request's view of the ECU."""

    live: LiveValues
    memory: DtcMemory
    identity: EcuIdentity = field(default_factory=EcuIdentity)
    clear_diagnostics: Callable[[], object] | None = None
    """Service 04's action; None makes service 04 answer "conditions not correct"."""
