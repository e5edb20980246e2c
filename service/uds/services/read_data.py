"""0x22 ReadDataByIdentifier: ``22 DID [DID ...]`` -> ``62 DID data [DID data ...]``.

Up to :data:`MAX_DIDS` identifiers per request; identifiers this ECU does not have are left
out of the answer, and if none is left the request is NRC 0x31 (ISO 14229-1). The values come
from the view; dbc/uds.py holds their layouts and scalings.
"""

from __future__ import annotations

from collections.abc import Callable

from dbc.uds import DIDS
from service.uds import nrc
from service.uds.nrc import Rejected
from service.uds.spec import ServerContext
from service.uds.view import UdsView

__all__ = ["MAX_DIDS", "VALUES", "did_value", "read_data_by_identifier"]

MAX_DIDS = 16
_KELVIN_AT_0_DEGC = 273.15


def _live(attribute: str, valid: str, factor: float) -> Callable[[UdsView], float | None]:
    def value(view: UdsView) -> float | None:
        live = view.live
        return getattr(live, attribute) * factor if getattr(live, valid) else None

    return value


def _indexed(attribute: str, index: int) -> Callable[[UdsView], float | None]:
    def value(view: UdsView) -> float | None:
        values = getattr(view, attribute)
        return None if values is None else 100.0 * values[index]

    return value


VALUES: dict[int, Callable[[UdsView], float | str | bytes | None]] = {
    0xF190: lambda v: v.identity.vin,
    0xF195: lambda v: v.software_version,
    0xF197: lambda v: v.identity.ecu_name,
    0xF1F0: lambda v: v.model_sha256,
    0x0100: _live("manifold_pressure_bar", "intake_manifold_valid", 100.0),  # bar -> kPa
    0x0101: _live("manifold_temperature_k", "intake_manifold_valid", 1.0),
    0x0102: _live("engine_speed_krpm", "engine_speed_throttle_valid", 1000.0),
    0x0103: _live("throttle_deg", "engine_speed_throttle_valid", 1.0),
    **{0x0110 + i: _indexed("residuals", i) for i in range(4)},
    **{0x0120 + i: _indexed("trims", i) for i in range(4)},
    0x0130: lambda v: v.decided_state,
    0x0131: lambda v: v.fault_type,
    0x0132: lambda v: v.fault_size_percent,
}
"""DID -> its physical value in the view (0xF186, the session, is the server's own)."""


def did_value(did: int, view: UdsView, session: int) -> bytes:
    """The data bytes of a DID."""
    spec = DIDS[did]
    if did == 0xF186:
        return spec.encode(session)
    return spec.encode(VALUES[did](view))


def read_data_by_identifier(request: bytes, server: ServerContext) -> bytes:
    body = request[1:]
    if not body or len(body) % 2 or len(body) // 2 > MAX_DIDS:
        raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, f"1-{MAX_DIDS} two-byte DIDs")
    dids = [int.from_bytes(body[i : i + 2], "big") for i in range(0, len(body), 2)]
    known = [did for did in dids if did in DIDS]
    if not known:
        raise Rejected(nrc.REQUEST_OUT_OF_RANGE, f"no DID of {body.hex(' ')} supported")
    view = server.view()
    session = server.session.current
    out = bytearray(b"\x62")
    for did in known:
        out += did.to_bytes(2, "big") + did_value(did, view, session)
    return bytes(out)
