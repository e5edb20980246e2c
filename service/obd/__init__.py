"""The OBD-II services this ECU answers, one pure module per service.

``handle(request, ecu, functional)`` (service/obd/dispatcher.py) turns a request payload into
the response payload or None; the ISO-TP transport is service/bus/obd_server.py's business.
"""

from service.obd.dispatcher import handle
from service.obd.ecu_view import EcuIdentity, EcuView

__all__ = ["handle", "EcuView", "EcuIdentity"]
