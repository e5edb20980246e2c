"""What the UDS handlers read (:class:`UdsView`) and what they may do (:class:`UdsActions`).

The runtime builds a view per request from a consistent snapshot (the DTC memory a copy), so
the handlers never hold the service's locks; the actions take them themselves and may do I/O,
so the server returns them as deferred answers (NRC 0x78 when slower than P2).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcMemory
from service.obd.ecu_view import EcuIdentity

__all__ = ["UdsView", "UdsActions"]


@dataclass(frozen=True)
class UdsView:
    live: LiveValues
    memory: DtcMemory
    identity: EcuIdentity = field(default_factory=EcuIdentity)
    software_version: str = ""
    model_sha256: bytes = b""
    decided_state: int | None = None
    """The classifier's decided Table 1 state; None before the first or while lost."""
    fault_type: int | None = None
    """The FdiFaultStatus FaultType code of the decision (None: none yet)."""
    fault_size_percent: float | None = None
    residuals: tuple[float, ...] | None = None
    """The front end's four residuals (fractions) of the latest sample; None for raw features
    or while no sample is classified."""
    trims: tuple[float, ...] | None = None
    """The baseline trims (fractions); None for raw features."""
    trims_learning: bool | None = None
    """The trims' learning phase is running; None for raw features."""


@dataclass(frozen=True)
class UdsActions:
    """The runtime's hooks. Each may block on I/O; each takes the locks it needs."""

    clear_diagnostics: Callable[[], object]
    """Service 0x14: as mode 04 (clears and persists the DTC memory)."""
    save_state: Callable[[], object]
    """ECUReset before its answer: the DTC memory, model and trims saved."""
    restart: Callable[[], object]
    """ECUReset after its answer: the pipeline starts again from the saved state."""
    relearn_trims: Callable[[], object] | None = None
    """Routine 0x0200; None when the classifier has no trims (raw features)."""
    end_operation_cycle: Callable[[], object] | None = None
    """Routine 0x0201."""
    persist_security: Callable[[dict[str, object]], object] | None = None
    """Write the security state (attempts, delay) to the state directory."""
