"""0x27 SecurityAccess: ``27 01`` -> ``67 01 seed``, ``27 02 key`` -> ``67 02``
(rules in service/uds/security.py)."""

from __future__ import annotations

from service.uds import nrc
from service.uds.nrc import Rejected
from service.uds.spec import ServerContext, UdsAnswer

__all__ = ["security_access", "REQUEST_SEED", "SEND_KEY"]

REQUEST_SEED = 0x01
SEND_KEY = 0x02


def security_access(request: bytes, server: ServerContext) -> UdsAnswer:
    security = server.security
    sub = request[1] & 0x7F

    def answer() -> bytes:
        if sub == REQUEST_SEED:
            if len(request) != 2:
                raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, "requestSeed takes no data")
            return bytes((0x67, REQUEST_SEED)) + security.request_seed()
        if len(request) != 2 + security.config.key_length:
            raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, "key of the wrong length")
        security.send_key(bytes(request[2:]))
        return bytes((0x67, SEND_KEY))

    return server.persisting(0x27, answer)
