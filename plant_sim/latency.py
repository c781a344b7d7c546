"""Network impairment: a latency model per direction and a timed delivery queue.

Pure: no clock, no I/O. Times are floats in seconds, passed in by the caller, so
the same queue runs in simulated time (lockstep, the in-process harness) and in
wall time (the real-time plant node, with ``time.monotonic()``).

The model (:class:`LatencyModel`), applied to each message pushed at time ``t``
-------------------------------------------------------------------------------
1. **Loss.** A two-state Gilbert-Elliott chain (states *good* and *bad*, start
   in *good*) steps once per message: good -> bad with probability
   ``burst_p_enter``, bad -> good with probability ``burst_p_exit``. In the bad
   state the message is lost with probability ``burst_loss``. Independently of
   the chain, every message is lost with probability ``loss``. The long-run loss
   rate is therefore ``1 - (1 - loss) * (1 - pi_bad * burst_loss)`` with
   ``pi_bad = burst_p_enter / (burst_p_enter + burst_p_exit)``
   (:meth:`LatencyModel.stationary_loss`); the mean burst length in the bad state
   is ``1 / burst_p_exit`` messages.
2. **Delay** ``d`` of a delivered message, in seconds, by ``jitter_dist``:

   * ``"uniform"``: ``delay + U(-jitter, +jitter)``, clipped at 0 (a negative
     sample becomes 0: with ``jitter <= delay`` nothing is clipped and the mean
     is ``delay``, the standard deviation ``jitter / sqrt(3)``).
   * ``"normal"``: ``delay + N(0, jitter**2)`` (sigma = ``jitter``), clipped at 0.
   * ``"pareto"``: ``delay + jitter * (X - 1)`` with ``X`` Pareto of shape
     ``pareto_shape`` (``P(X > x) = x**-shape`` for ``x >= 1``), i.e. a Lomax
     tail of scale ``jitter``: ``delay`` is the minimum, the median is
     ``delay + jitter * (2**(1/shape) - 1)``, the mean ``delay + jitter /
     (shape - 1)`` (shape > 1) and ``P(d - delay > e) = (1 + e/jitter)**-shape``.
     Heavy tailed: the default shape 3 has a finite variance but no third moment.
3. **Order.** ``reorder=False`` (FIFO, the default): a message is never
   delivered before one pushed earlier; its delivery time is
   ``max(t + d, previous delivery)``. ``reorder=True``: every message keeps its
   own ``t + d``, so jitter larger than the message spacing reorders them.
4. **Duplication.** With probability ``duplicate`` a delivered message is
   delivered twice; the copy gets its own delay draw (and obeys the order rule).

Equal delivery times come out in push order. The same seed and the same
sequence of pushes give the same deliveries, bit for bit.
"""

from __future__ import annotations

from array import array

import heapq
import math
import random
import re
from dataclasses import asdict, dataclass, replace
from typing import Any, Generic, TypeVar

import numpy as np

from snpid.protocol.stats import distribution

T = TypeVar("T")

JITTER_DISTS: tuple[str, ...] = ("uniform", "normal", "pareto")


def _check_nonneg(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"latency {name} must be a number, got {value!r}")
    if math.isnan(value) or math.isinf(value) or value < 0.0:
        raise ValueError(f"latency {name} must be a finite number >= 0, got {value!r}")


def _check_prob(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"latency {name} must be a probability, got {value!r}")
    if not (0.0 <= value <= 1.0):  # also rejects NaN
        raise ValueError(f"latency {name} must be a probability in [0, 1], got {value!r}")


@dataclass(frozen=True, slots=True)
class LatencyModel:
    """One direction's impairment. See the module docstring for exact semantics.

    Parameters
    ----------
    delay : float
        Constant delay, s.
    jitter : float
        Jitter scale, s: half-width (uniform), sigma (normal) or Lomax scale (pareto).
    jitter_dist : str
        ``"uniform"``, ``"normal"`` or ``"pareto"``.
    loss : float
        Independent loss probability of every message.
    burst_p_enter, burst_p_exit : float
        Gilbert-Elliott transition probabilities good -> bad and bad -> good, per message.
    burst_loss : float
        Loss probability in the bad state.
    reorder : bool
        False: FIFO; True: each message keeps its own delay (jitter reorders).
    duplicate : float
        Probability that a delivered message is delivered a second time.
    pareto_shape : float
        Tail index of the pareto jitter (> 0; > 2 for a finite variance).
    """

    delay: float = 0.0
    jitter: float = 0.0
    jitter_dist: str = "uniform"
    loss: float = 0.0
    burst_p_enter: float = 0.0
    burst_p_exit: float = 0.5
    burst_loss: float = 1.0
    reorder: bool = False
    duplicate: float = 0.0
    pareto_shape: float = 3.0

    def __post_init__(self) -> None:
        _check_nonneg("delay", self.delay)
        _check_nonneg("jitter", self.jitter)
        if self.jitter_dist not in JITTER_DISTS:
            raise ValueError(f"latency jitter_dist must be one of {', '.join(JITTER_DISTS)}, got {self.jitter_dist!r}")
        for name in ("loss", "burst_p_enter", "burst_p_exit", "burst_loss", "duplicate"):
            _check_prob(name, getattr(self, name))
        if not isinstance(self.reorder, bool):
            raise ValueError(f"latency reorder must be a bool, got {self.reorder!r}")
        _check_nonneg("pareto_shape", self.pareto_shape)
        if self.pareto_shape == 0.0:
            raise ValueError(f"latency pareto_shape must be > 0, got {self.pareto_shape!r}")

    @classmethod
    def none(cls) -> "LatencyModel":
        """No impairment: zero delay, no loss, FIFO."""
        return cls()

    @property
    def is_none(self) -> bool:
        """True when this model never delays, drops or duplicates anything."""
        return self.delay == 0.0 and self.jitter == 0.0 and self.loss == 0.0 and (self.burst_p_enter == 0.0 or self.burst_loss == 0.0) and self.duplicate == 0.0

    def stationary_loss(self) -> float:
        """Long-run fraction of messages lost (independent and burst loss combined)."""
        denom = self.burst_p_enter + self.burst_p_exit
        pi_bad = 0.0 if self.burst_p_enter == 0.0 else (1.0 if denom == 0.0 else self.burst_p_enter / denom)
        return 1.0 - (1.0 - self.loss) * (1.0 - pi_bad * self.burst_loss)

    def mean_delay(self) -> float:
        """Mean delay before clipping and FIFO (exact for uniform/normal when nothing is clipped)."""
        if self.jitter_dist == "pareto" and self.jitter > 0.0:
            return math.inf if self.pareto_shape <= 1.0 else self.delay + self.jitter / (self.pareto_shape - 1.0)
        return self.delay

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dict (msgpack/JSON friendly)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LatencyModel":
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        return cls(**d)

    def sample_delay(self, rng: random.Random) -> float:
        """One delay draw (s) from this model's distribution, clipped at 0."""
        if self.jitter == 0.0:
            return self.delay
        if self.jitter_dist == "uniform":
            d = self.delay + rng.uniform(-self.jitter, self.jitter)
        elif self.jitter_dist == "normal":
            d = self.delay + rng.gauss(0.0, self.jitter)
        else:
            d = self.delay + self.jitter * (rng.paretovariate(self.pareto_shape) - 1.0)
        return d if d > 0.0 else 0.0


def per_direction(common: LatencyModel, cmd_delay: float | None = None, odom_delay: float | None = None) -> tuple[LatencyModel, LatencyModel]:
    """The (command, odometry) models: ``common`` in both directions, each delay overridable."""
    cmd = common if cmd_delay is None else replace(common, delay=cmd_delay)
    odom = common if odom_delay is None else replace(common, delay=odom_delay)
    return cmd, odom


class DeliveryQueue(Generic[T]):
    """A timed delivery queue applying a :class:`LatencyModel`.

    ``push(item, t)`` schedules ``item`` (sent at ``t``) and returns its delivery
    time, or None if the model lost it; ``pop_due(t)`` returns every entry due at
    or before ``t`` as ``(delivery_time, item)`` in delivery order. Delays are
    recorded when entries are popped (``delays``), so :meth:`stats` describes what
    was actually delivered.

    Parameters
    ----------
    model : LatencyModel
    seed : int or str
        Seed of the queue's own ``random.Random`` stream.
    """

    __slots__ = ("model", "_rng", "_heap", "_counter", "_last_delivery", "_bad", "_max_index", "delays", "sent", "lost", "duplicated", "delivered", "reordered")

    def __init__(self, model: LatencyModel | None = None, seed: int | str = 0) -> None:
        self.model = LatencyModel.none() if model is None else model
        self._rng = random.Random(seed)
        self._heap: list[tuple[float, int, int, float, T]] = []  # (delivery, order, msg index, push time, item)
        self._counter = 0
        self._last_delivery = -math.inf
        self._bad = False
        self._max_index = -1
        self.delays: array[float] = array("d")  # 8 B a delivery: a plant can run for days
        self.sent = 0
        self.lost = 0
        self.duplicated = 0
        self.delivered = 0
        self.reordered = 0

    def __len__(self) -> int:
        return len(self._heap)

    def _lost(self) -> bool:
        m, rng = self.model, self._rng
        if m.burst_p_enter > 0.0 or self._bad:
            if self._bad:
                if rng.random() < m.burst_p_exit:
                    self._bad = False
            elif rng.random() < m.burst_p_enter:
                self._bad = True
        lost = False
        if m.loss > 0.0 and rng.random() < m.loss:
            lost = True
        if self._bad and m.burst_loss > 0.0 and rng.random() < m.burst_loss:
            lost = True
        return lost

    def _schedule(self, item: T, t: float, index: int) -> float:
        d = self.model.sample_delay(self._rng)
        when = t + d
        if not self.model.reorder and when < self._last_delivery:
            when = self._last_delivery
        if when > self._last_delivery:
            self._last_delivery = when
        heapq.heappush(self._heap, (when, self._counter, index, t, item))
        self._counter += 1
        return when

    def push(self, item: T, t: float) -> float | None:
        """Send ``item`` at time ``t``; return its delivery time, or None if lost."""
        index = self.sent
        self.sent += 1
        if self._lost():
            self.lost += 1
            return None
        when = self._schedule(item, t, index)
        if self.model.duplicate > 0.0 and self._rng.random() < self.model.duplicate:
            self.duplicated += 1
            self._schedule(item, t, index)
        return when

    def pop_due(self, t: float) -> list[tuple[float, T]]:
        """Remove and return the entries due at or before ``t``, in delivery order."""
        out: list[tuple[float, T]] = []
        heap = self._heap
        while heap and heap[0][0] <= t:
            when, _, index, pushed, item = heapq.heappop(heap)
            self.delays.append(when - pushed)
            self.delivered += 1
            if index < self._max_index:
                self.reordered += 1
            elif index > self._max_index:
                self._max_index = index
            out.append((when, item))
        return out

    def next_due(self) -> float | None:
        """Delivery time of the next entry, or None when empty."""
        return self._heap[0][0] if self._heap else None

    def stats(self) -> dict[str, Any]:
        """Counters and the distribution of the delays actually applied (s)."""
        return {
            "sent": self.sent,
            "lost": self.lost,
            "duplicated": self.duplicated,
            "delivered": self.delivered,
            "reordered": self.reordered,
            "pending": len(self._heap),
            # sorted: the summary of what was applied, whatever order it was delivered in (the batch
            # engine computes the same delays per message and must report the same bits)
            "delay": {"count": len(self.delays), **distribution(_sorted(self.delays))},  # count: version 1's name of n
        }


def _sorted(delays: Any) -> Any:
    """The delays sorted: as a numpy array for the plant's ``array('d')`` (the same values, so
    the same summary to the bit, without a Python float per delay: at the default 1 kHz odometry
    a 10-minute run holds 600,000, and ``sorted()`` plus the summary of the list took 2 s, so a
    status query stopped the odometry and outlasted the controller's 1 s timeout), else ``sorted``."""
    if isinstance(delays, array):
        return np.sort(np.array(delays, dtype=np.float64))
    return sorted(delays)


# ----------------------------------------------------------------------------- parsing
_UNITS = {"ns": 1e-9, "us": 1e-6, "µs": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0}
_DURATION = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([a-zµ]*)\s*$")


def parse_duration(text: str) -> float:
    """Parse a duration to seconds: ``"50ms"``, ``"0.2s"``, ``"1e-3s"``, ``"250us"``.

    A bare number means milliseconds (``"50"`` -> 0.05). Units: ns, us (µs), ms,
    s, min. The value must be finite and >= 0. Raises ValueError naming the text.
    """
    if not isinstance(text, str):
        raise ValueError(f"invalid duration {text!r}: expected text such as '50ms' or '0.2s'")
    m = _DURATION.match(text)
    if not m:
        raise ValueError(f"invalid duration {text!r}: expected a number with an optional unit (ns, us, ms, s, min), e.g. '50ms'")
    number, unit = m.groups()
    unit = unit or "ms"
    if unit not in _UNITS:
        raise ValueError(f"invalid duration {text!r}: unknown unit {unit!r} (use ns, us, ms, s or min)")
    value = float(number) * _UNITS[unit]
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"invalid duration {text!r}: must be finite and >= 0")
    return value
