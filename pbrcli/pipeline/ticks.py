"""Log-time timer ticks: the tracking iterations that no detection message drove.

The authors' 3D points tracker counted a *tracking iteration* on every
detection message and, from a 2 Hz wall-clock timer, whenever no message had
come since the previous timer callback. Deregistration (``T_pts_missing``)
counts these iterations, so replay must reproduce the timer from log time.
"""

from __future__ import annotations

import math


class TickClock:
    """A periodic timer in log time that fires only in periods without a detection message.

    The timer fires at ``t_k = t_0 + k / rate_hz`` (s, log time), ``t_0`` the
    first log time it is shown. At each firing ``t_k`` the clock emits a tick
    when no detection message arrived in ``(t_{k-1}, t_k]``, as the authors'
    ROS timer callback did.

    Parameters
    ----------
    rate_hz : float
        Timer rate (Hz), ``cfg.points.timer_hz``; must be positive.
    """

    def __init__(self, rate_hz: float) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"timer rate must be positive, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self._t0: float | None = None
        self._k = 0  # index of the next firing
        self._message_in_period = False

    def _next_firing(self) -> float:
        assert self._t0 is not None
        return self._t0 + self._k * self.period

    def step(self, t: float, is_detection: bool) -> list[float]:
        """Advance the clock to log time ``t`` (s); return the tick stamps due before ``t``.

        Call it for every message in log-time order, with ``is_detection``
        True for detection messages. A firing at exactly ``t`` is handled
        before a detection at ``t`` is counted (the timer callback ran first).
        A log time earlier than the clock's is ignored (logs are ordered).
        """
        if self._t0 is None:
            self._t0 = t
            self._k = 1
            self._message_in_period = is_detection
            return []
        ticks: list[float] = []
        while self._next_firing() <= t:
            if not self._message_in_period:
                ticks.append(self._next_firing())
            self._message_in_period = False
            self._k += 1
        if is_detection:
            self._message_in_period = True
        return ticks
