"""The UDS (ISO 14229-1) server of this ECU on its physical request ID, beside OBD-II.

Pure parts, one small module per concern: the diagnostic session and its S3 timeout
(:mod:`~service.uds.session`), security access (:mod:`~service.uds.security`), the DTC status
byte (:mod:`~service.uds.dtc_status`), one module per service, and :class:`UdsServer`, which
checks a request in the order ISO 14229-1 gives (service, session, security, sub-function,
length) and dispatches it. No bus, no threads, no files: the clock, the random seed source, the
view of the ECU and its actions (clear, relearn, save, restart) are injected; answers that need
I/O come back as a :class:`~service.bus.pending.DeferredAnswer` the transport runs with NRC
0x78 (response pending) when it takes longer than P2. docs/uds.md describes the services.
"""

from service.uds.server import UdsServer, is_uds_request
from service.uds.view import UdsActions, UdsView

__all__ = ["UdsServer", "UdsActions", "UdsView", "is_uds_request"]
