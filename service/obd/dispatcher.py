"""The OBD-II request dispatcher: one pure function from request bytes to response bytes.

Negative-response policy (docs/obd.md): on physical addressing (0x7E0) an unknown service is
``7F SID 11``, a malformed request or an unsupported PID/MID/InfoType ``7F SID 12``, a supported
PID that cannot be answered now (stale sensor frames) ``7F SID 22``. On functional addressing
(0x7DF), which every emissions ECU hears, the ECU stays silent instead, as ISO 15031-5 practice
and ISO 14229's suppression of 0x11/0x12 on functional requests have it: another ECU may be the
one that answers.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from service.obd import mode0a, mode01, mode02, mode03, mode04, mode06, mode07, mode09
from service.obd.ecu_view import EcuView
from service.obd.responses import NRC_SERVICE_NOT_SUPPORTED, RequestRejected, negative_response

__all__ = ["HANDLERS", "handle"]

log = logging.getLogger(__name__)

HANDLERS: dict[int, Callable[[bytes, EcuView], bytes]] = {
    mode01.SID: mode01.handle,
    mode02.SID: mode02.handle,
    mode03.SID: mode03.handle,
    mode04.SID: mode04.handle,
    mode06.SID: mode06.handle,
    mode07.SID: mode07.handle,
    mode09.SID: mode09.handle,
    mode0a.SID: mode0a.handle,
}


def handle(request: bytes, ecu: EcuView, functional: bool) -> bytes | None:
    """The response to ``request``, or None for no answer at all.

    An empty request has no service ID to refuse, so it gets no answer either way.
    """
    if not request:
        return None
    sid = request[0]
    handler = HANDLERS.get(sid)
    if handler is None:
        log.debug("service 0x%02X not supported", sid)
        return None if functional else negative_response(sid, NRC_SERVICE_NOT_SUPPORTED)
    try:
        return handler(bytes(request), ecu)
    except RequestRejected as rejected:
        log.debug("request %s rejected: %s", bytes(request).hex(" "), rejected.reason)
        return None if functional else negative_response(sid, rejected.nrc)
