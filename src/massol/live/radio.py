"""The emulated radio: what happens to a broadcast between its sender and each listener.

Pure decisions from a ``numpy.random.Generator`` (no sockets, no clocks):
given one genuine frame and who may hear it, :meth:`Radio.deliveries` says
which datagrams reach which listener after what delay:

* **loss** and the **range limit** are decided by the emulator (the loss
  uses the scenario's radio stream, so a swarm loses the very messages
  ``massol simulate`` loses); a message that survives is delivered after
  ``delay + jitter * U(0, 1)`` seconds;
* **duplicate**: with this probability a second copy follows (the
  listener's replay window drops it);
* **reorder**: with this probability the delivery is held back behind the
  others of its step (a listener sorts a step's messages by sender, so
  order within a step never changes its estimate);
* attacks, per (broadcast, listener) with the rates of :class:`Attacks`:
  **forged** (the genuine header with its payload, sequence number or
  sender altered and a random tag), **replay** (a genuine frame captured
  in an earlier step, sent again verbatim) and **garbage** (1 to 64 random
  bytes).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from massol.errors import MassolError
from massol.live import wire

ATTACKS = ("forged", "replay", "garbage")
REORDER_LAG_S = 2e-3  # how far a reordered delivery is held back
CAPTURE = 512  # genuine frames the replaying attacker remembers


class RadioError(MassolError):
    """A malformed radio or attack option."""


@dataclass(frozen=True)
class RadioConfig:
    """The ``[radio]`` section: ``loss`` (probability; None: the scenario's
    ``cooperation.drop_rate``), ``delay`` and ``jitter`` (seconds),
    ``duplicate`` and ``reorder`` (probabilities), ``range_limit`` (tiles;
    None: unlimited) and ``window`` (seconds a step stays open after its last
    broadcast; later deliveries are dropped as late)."""

    loss: float | None = None
    delay: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    range_limit: float | None = None
    window: float = 0.01

    @classmethod
    def of(cls, sc) -> "RadioConfig":
        return cls(sc.radio_loss, sc.radio_delay, sc.radio_jitter, sc.radio_duplicate, sc.radio_reorder,
                   sc.radio_range_limit, sc.radio_window)


@dataclass(frozen=True)
class Attacks:
    """Injection rates per (broadcast, listener), each in [0, 1]."""

    forged: float = 0.0
    replay: float = 0.0
    garbage: float = 0.0

    @classmethod
    def parse(cls, text: str | None) -> "Attacks":
        """``"forged:0.2,replay:0.2,garbage:0.1"`` (any subset; ``None`` or "" for none)."""
        if not text:
            return cls()
        values = {}
        for part in text.split(","):
            name, sep, value = part.strip().partition(":")
            if not sep or name not in ATTACKS:
                raise RadioError(f"--inject takes NAME:RATE pairs with NAME in {ATTACKS}, got {part!r}")
            try:
                rate = float(value)
            except ValueError:
                raise RadioError(f"--inject rate of {name} must be a number in [0, 1], got {value!r}") from None
            if not 0 <= rate <= 1:
                raise RadioError(f"--inject rate of {name} must lie in [0, 1], got {rate}")
            values[name] = rate
        return cls(**values)


@dataclass(frozen=True)
class Delivery:
    """One datagram for ``listener`` after ``delay`` seconds; ``kind`` is
    ``genuine``, ``duplicate``, ``forged``, ``replay`` or ``garbage``."""

    listener: int
    delay: float
    frame: bytes
    kind: str


class Radio:
    """Delivery decisions of one flight (see the module docstring)."""

    def __init__(self, config: RadioConfig, attacks: Attacks, rng: np.random.Generator):
        self.config = config
        self.attacks = attacks
        self.rng = rng
        self._captured: deque[bytes] = deque(maxlen=CAPTURE)
        self._this_step: list[bytes] = []

    def deliveries(self, frame: bytes, hears: np.ndarray, listeners: np.ndarray) -> list[Delivery]:
        """Datagrams caused by one genuine broadcast ``frame``.

        ``listeners`` ``(n,)`` int: every agent that could receive it (alive,
        not the sender); ``hears`` ``(n,)`` bool: which of them the message
        reaches (not lost, within range).  Attacks target every listener.
        """
        c, a, rng = self.config, self.attacks, self.rng
        out = []
        u = rng.random((len(listeners), 8))
        for i, k in enumerate(np.asarray(listeners).tolist()):
            if hears[i]:
                delay = c.delay + c.jitter * u[i, 0] + (REORDER_LAG_S if u[i, 1] < c.reorder else 0.0)
                out.append(Delivery(k, delay, frame, "genuine"))
                if u[i, 2] < c.duplicate:
                    out.append(Delivery(k, c.delay + c.jitter * u[i, 3], frame, "duplicate"))
            if u[i, 4] < a.forged:
                out.append(Delivery(k, c.delay, self.forge(frame), "forged"))
            if u[i, 5] < a.replay and self._captured:
                old = self._captured[int(u[i, 7] * len(self._captured)) % len(self._captured)]
                out.append(Delivery(k, c.delay, old, "replay"))
            if u[i, 6] < a.garbage:
                out.append(Delivery(k, c.delay, rng.bytes(int(rng.integers(1, 65))), "garbage"))
        self._this_step.append(frame)
        return out

    def end_step(self) -> None:
        """The step's genuine frames become replayable from the next step on."""
        self._captured.extend(self._this_step)
        self._this_step = []

    def forge(self, frame: bytes) -> bytes:
        """A valid-looking frame with a bad tag: the genuine header with its
        payload scrambled, its sequence number pushed far ahead (the attack
        that blocks a replay window updated before the tag is checked) or its sender changed."""
        rng = self.rng
        body = bytearray(frame[:-wire.TAG_BYTES])
        how = int(rng.integers(3))
        if how == 0 and len(body) > wire.HEADER_BYTES:
            body[wire.HEADER_BYTES:] = rng.bytes(len(body) - wire.HEADER_BYTES)
        elif how == 1:
            version, kind, sender, seq, step = wire.HEADER.unpack_from(body)
            body[:wire.HEADER_BYTES] = wire.HEADER.pack(version, kind, sender, (seq + 100000) % 2 ** 32, step)
        else:
            body[2] = (body[2] + 1 + int(rng.integers(3))) % 4
        return bytes(body) + rng.bytes(wire.TAG_BYTES)
