"""0x31 RoutineControl: ``31 type RID(2)`` -> ``71 type RID [status]``.

=======  ======================  ===========================================================
RID      routine                 control types
=======  ======================  ===========================================================
0x0200   relearn-trims           0x01 start: forget the baseline trims and save (--relearn);
                                 0x03 results: ``01`` learning phase running, ``02`` learnt
0x0201   end-operation-cycle     0x01 start: close the operation cycle as a key-off would,
                                 the DTC memory saved
=======  ======================  ===========================================================

Start (0x01) and stop (0x02) only in the extended session (else NRC 0x7E) and only after
SecurityAccess (else 0x33); results (0x03) in any session, of a routine started since the
server started (else 0x24). A control type a routine has not is NRC 0x12, an unknown RID 0x31,
relearning without trims (raw features) 0x22.
"""

from __future__ import annotations

from dbc.uds import ROUTINE_END_OPERATION_CYCLE, ROUTINE_RELEARN_TRIMS, ROUTINES
from service.bus.pending import DeferredAnswer
from service.uds import nrc
from service.uds.nrc import Rejected
from service.uds.spec import ServerContext, UdsAnswer

__all__ = ["START", "STOP", "RESULTS", "routine_control"]

START, STOP, RESULTS = 0x01, 0x02, 0x03
LEARNING, LEARNT = 0x01, 0x02


def routine_control(request: bytes, server: ServerContext) -> UdsAnswer:
    control = request[1] & 0x7F
    if control in (START, STOP) and not server.security.unlocked:
        raise Rejected(nrc.SECURITY_ACCESS_DENIED, "routine control needs security access")
    if len(request) != 4:
        raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, "31 type RID, no option record")
    rid = int.from_bytes(request[2:4], "big")
    if rid not in ROUTINES:
        raise Rejected(nrc.REQUEST_OUT_OF_RANGE, f"routine 0x{rid:04X}")
    head = bytes((0x71, control)) + request[2:4]
    actions = server.actions
    if control == STOP:
        raise Rejected(nrc.SUBFUNCTION_NOT_SUPPORTED, f"routine 0x{rid:04X} cannot be stopped")
    if control == RESULTS:
        if rid not in server.routine_started or rid != ROUTINE_RELEARN_TRIMS:
            raise Rejected(nrc.REQUEST_SEQUENCE_ERROR, f"routine 0x{rid:04X} has no results")
        learning = server.view().trims_learning
        return head + bytes((LEARNING if learning else LEARNT,))
    if rid == ROUTINE_RELEARN_TRIMS:
        action = actions.relearn_trims
        if action is None:
            raise Rejected(nrc.CONDITIONS_NOT_CORRECT, "the classifier has no trims")
    else:
        assert rid == ROUTINE_END_OPERATION_CYCLE
        action = actions.end_operation_cycle
        if action is None:
            raise Rejected(nrc.CONDITIONS_NOT_CORRECT, "no operation cycle to close")
    run = action

    def work() -> bytes:
        run()
        server.routine_started.add(rid)
        return head

    return DeferredAnswer(0x31, work)
