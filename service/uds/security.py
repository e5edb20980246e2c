"""SecurityAccess (ISO 14229-1 service 0x27): seed and key, failed attempts and the delay.

One level (requestSeed 0x01, sendKey 0x02). The key is ``algorithm(secret, seed)``, the
algorithm chosen by name from :data:`KEY_ALGORITHMS` and the secret from the settings: the
project ships no secret for deployment, and without one security access is disabled (service
0x27 is not supported and every protected routine is refused, NRC 0x33).

- requestSeed while unlocked answers an all-zero seed (ISO 14229-1); otherwise a fresh random
  seed, which one sendKey may use: a sendKey without a seed is NRC 0x24.
- A wrong key is NRC 0x35 and counts a failed attempt; the attempt that reaches
  ``max_attempts`` is NRC 0x36 and starts the delay, during which requestSeed and sendKey are
  NRC 0x37. When the delay has passed the count starts again from zero.
- The count and the end of the delay (wall-clock seconds) are :class:`SecurityState`, which the
  caller persists after every change (:attr:`SecurityAccess.changed`), so that neither a
  restart nor an ECU reset clears them; a delay that a clock set backwards would stretch is
  capped at ``delay_s`` from now.
"""

from __future__ import annotations

import hmac
import math
import secrets
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from dbc.uds import KEY_ALGORITHMS, hmac_sha256_key
from service.uds import nrc
from service.uds.nrc import Rejected

__all__ = [
    "KEY_ALGORITHMS",
    "SecurityConfig",
    "SecurityState",
    "SecurityAccess",
    "hmac_sha256_key",
]


@dataclass(frozen=True)
class SecurityConfig:
    """Validated; ``secret`` None disables security access."""

    secret: bytes | None = None
    algorithm: str = "hmac-sha256"
    max_attempts: int = 3
    delay_s: float = 10.0
    seed_length: int = 8
    key_length: int = 8

    def __post_init__(self) -> None:
        if self.algorithm not in KEY_ALGORITHMS:
            names = ", ".join(sorted(KEY_ALGORITHMS))
            raise ValueError(f"key algorithm {self.algorithm!r} unknown (known: {names})")
        if self.secret is not None and len(self.secret) < 8:
            raise ValueError("the security secret must be at least 8 bytes")
        if isinstance(self.max_attempts, bool) or not 1 <= self.max_attempts <= 255:
            raise ValueError(f"max_attempts must be 1-255, got {self.max_attempts!r}")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"delay_s must be >= 0, got {self.delay_s!r}")
        if not (1 <= self.seed_length <= 32 and 1 <= self.key_length <= 32):
            raise ValueError("seed and key lengths must be 1-32 bytes")

    @property
    def enabled(self) -> bool:
        return self.secret is not None


@dataclass(frozen=True)
class SecurityState:
    """What survives a restart: failed attempts and the wall-clock end of the delay."""

    failed_attempts: int = 0
    delay_until_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"version": 1, **self.__dict__}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SecurityState:
        if not isinstance(data, Mapping) or data.get("version") != 1:
            raise ValueError(f"security state: expected version 1, got {data!r}")
        attempts, until = data.get("failed_attempts"), data.get("delay_until_s")
        if isinstance(attempts, bool) or not isinstance(attempts, int) or attempts < 0:
            raise ValueError(f"security state failed_attempts: {attempts!r}")
        if (
            isinstance(until, bool)
            or not isinstance(until, int | float)
            or not math.isfinite(until)
        ):
            raise ValueError(f"security state delay_until_s: {until!r}")
        return cls(attempts, float(until))


class SecurityAccess:
    """The seed/key state machine; ``wall_clock`` in seconds (time.time), ``random_bytes``
    the seed source (``secrets.token_bytes``)."""

    def __init__(
        self,
        config: SecurityConfig,
        state: SecurityState | None = None,
        *,
        wall_clock: Callable[[], float],
        random_bytes: Callable[[int], bytes] = secrets.token_bytes,
    ) -> None:
        self.config = config
        self.state = state or SecurityState()
        self._wall_clock = wall_clock
        self._random_bytes = random_bytes
        self._seed: bytes | None = None
        self.unlocked = False
        self.changed = False
        """The state changed since the caller last persisted it (it resets the flag)."""
        if self.state.failed_attempts >= config.max_attempts and self.state.delay_until_s <= 0:
            # A count at the limit without a delay (another configuration): start the delay.
            self._set_state(
                SecurityState(self.state.failed_attempts, wall_clock() + config.delay_s)
            )

    def lock(self) -> None:
        """A session change or reset: locked, and any seed handed out is void."""
        self.unlocked = False
        self._seed = None

    def delay_remaining_s(self) -> float:
        if self.state.delay_until_s <= 0:
            return 0.0
        now = self._wall_clock()
        remaining = self.state.delay_until_s - now
        if remaining > self.config.delay_s:  # the clock was set back: anchor the cap at now
            remaining = self.config.delay_s
            self._set_state(SecurityState(self.state.failed_attempts, now + remaining))
        if remaining <= 0:
            self._set_state(SecurityState())  # the delay has passed: attempts from zero
            return 0.0
        return remaining

    def request_seed(self) -> bytes:
        if self.delay_remaining_s() > 0:
            raise Rejected(nrc.REQUIRED_TIME_DELAY_NOT_EXPIRED, "security access delay running")
        if self.unlocked:
            return bytes(self.config.seed_length)
        self._seed = self._random_bytes(self.config.seed_length)
        return self._seed

    def send_key(self, key: bytes) -> None:
        """Unlock, or raise :class:`Rejected` (0x24, 0x35, 0x36, 0x37)."""
        if self.delay_remaining_s() > 0:
            raise Rejected(nrc.REQUIRED_TIME_DELAY_NOT_EXPIRED, "security access delay running")
        seed, self._seed = self._seed, None
        if seed is None:
            raise Rejected(nrc.REQUEST_SEQUENCE_ERROR, "sendKey without a requested seed")
        config = self.config
        assert config.secret is not None  # the server offers 0x27 only when enabled
        expected = KEY_ALGORITHMS[config.algorithm](config.secret, seed, config.key_length)
        if hmac.compare_digest(expected, key):
            self.unlocked = True
            if self.state.failed_attempts:
                self._set_state(SecurityState())
            return
        attempts = self.state.failed_attempts + 1
        if attempts >= config.max_attempts:
            self._set_state(SecurityState(attempts, self._wall_clock() + config.delay_s))
            raise Rejected(nrc.EXCEEDED_NUMBER_OF_ATTEMPTS, f"{attempts} invalid keys")
        self._set_state(SecurityState(attempts, 0.0))
        raise Rejected(nrc.INVALID_KEY, f"invalid key ({attempts} of {config.max_attempts})")

    def _set_state(self, state: SecurityState) -> None:
        if state != self.state:
            self.state = state
            self.changed = True
