"""The MASSOL wire format: frames, their authentication tag and the per-sender replay window.

Pure functions on bytes (no sockets, no clocks); ``docs/wire.md`` has the
byte table.  A frame is

    version u8 | type u8 | sender u8 | seq u32 | step u32 | payload | tag (8 bytes)

all big-endian, where ``tag`` is HMAC-SHA256(key, everything before it)
truncated to its first 8 bytes.  :class:`Verifier` checks a datagram in a
fixed order (length, version, type, **tag**, sender, replay window, then the
caller's payload and step checks) and changes its state (the sender's replay window) only after every check
passed, so a forged frame with a far-future sequence number cannot block
the genuine stream (the failure of MAVLink 2 signing implementations that
update the timestamp before checking the signature).

Payloads (see the byte table): the observation of the set sensor (labels
packed in nibbles) or the rows of the descriptor sensor's view table, set
probabilities quantized to u16, and the agent's report to the emulator.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass

import numpy as np

from massol.errors import MassolError
from massol.sensors.base import SetObservation, ViewObservation

VERSION = 1
TAG_BYTES = 8
HEADER = struct.Struct(">BBBII")  # version, type, sender, seq, step
HEADER_BYTES = HEADER.size  # 11
MIN_FRAME = HEADER_BYTES + TAG_BYTES
MAX_DATAGRAM = 65507
EMULATOR_ID = 255
MAX_AGENTS = 255
MIN_KEY_BYTES = 16

# Frame types.  Emulator -> agent: STEP (the agent's camera and IMU of one
# step), END (the step's radio window closed), STOP, PLAN (guided swarms: choose
# the move of a step).  Agent -> emulator: HELLO, REPORT, COMMAND (the chosen
# move).  Agent -> radio (over the air): SETS, RAW.
STEP, END, STOP, PLAN, HELLO, REPORT, COMMAND, SETS, RAW = 1, 2, 3, 4, 16, 17, 18, 32, 33
TYPES = {STEP: "step", END: "end", STOP: "stop", PLAN: "plan", HELLO: "hello", REPORT: "report",
         COMMAND: "command", SETS: "sets", RAW: "raw"}
BROADCAST_TYPES = (SETS, RAW)

# Why a datagram was rejected, in the order the checks run.
REASONS = ("envelope", "short", "version", "type", "sender", "tag", "replay", "payload", "stale", "future")
REPLAY_WINDOW = 64

# Observation payload: first byte = kind << 4 | flags | depth.
OBS_SET_NIBBLE, OBS_SET_BYTE, OBS_VIEW, OBS_VIEW16 = 0, 1, 2, 3
REPEAT_FLAG = 0x08
ENVELOPE = struct.Struct(">Id")  # delivery id, measured range (tiles)


class WireError(MassolError):
    """A datagram that is not a valid, authentic, fresh MASSOL frame; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"rejected datagram ({reason})" + (f": {detail}" if detail else ""))
        self.reason = reason


@dataclass(frozen=True)
class Frame:
    """A decoded frame: ``kind`` (a type of :data:`TYPES`), ``sender`` (agent
    id 0..254 or :data:`EMULATOR_ID`), ``seq`` (the sender's counter),
    ``step`` (the flight step the frame belongs to: the swarm's clock) and
    the raw ``payload``."""

    kind: int
    sender: int
    seq: int
    step: int
    payload: bytes


def read_key(path) -> bytes:
    """The shared key: every byte of the file ``path`` (at least 16)."""
    try:
        with open(path, "rb") as f:
            key = f.read(4096)
    except OSError as e:
        raise MassolError(f"key file {path}: {e.strerror or e}") from None
    if len(key) < MIN_KEY_BYTES:
        raise MassolError(f"key file {path} holds {len(key)} bytes; a key needs at least {MIN_KEY_BYTES}")
    return key


def tag(key: bytes, body: bytes) -> bytes:
    """HMAC-SHA256 of ``body`` truncated to :data:`TAG_BYTES` bytes."""
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]


def encode_frame(key: bytes, kind: int, sender: int, seq: int, step: int, payload: bytes = b"") -> bytes:
    """One authenticated frame (see the module docstring)."""
    if kind not in TYPES:
        raise ValueError(f"unknown frame type {kind}")
    if not 0 <= sender <= 255 or not 0 <= seq < 2 ** 32 or not 0 <= step < 2 ** 32:
        raise ValueError(f"sender {sender}, seq {seq} or step {step} out of range")
    body = HEADER.pack(VERSION, kind, sender, seq, step) + bytes(payload)
    frame = body + tag(key, body)
    if len(frame) > MAX_DATAGRAM:
        raise MassolError(f"a {TYPES[kind]} frame of {len(frame)} bytes exceeds a UDP datagram ({MAX_DATAGRAM})")
    return frame


def parse_frame(key: bytes, data: bytes) -> Frame:
    """Decode and authenticate one frame, without any replay check; raises :class:`WireError`."""
    data = bytes(data)
    if len(data) < MIN_FRAME:
        raise WireError("short", f"{len(data)} bytes, a frame has at least {MIN_FRAME}")
    version, kind, sender, seq, step = HEADER.unpack_from(data)
    if version != VERSION:
        raise WireError("version", f"version {version}, this side speaks {VERSION}")
    if kind not in TYPES:
        raise WireError("type", f"unknown frame type {kind}")
    body, got = data[:-TAG_BYTES], data[-TAG_BYTES:]
    if not hmac.compare_digest(tag(key, body), got):
        raise WireError("tag", f"bad authentication tag on a {TYPES[kind]} frame from sender {sender}")
    return Frame(kind, sender, seq, step, body[HEADER_BYTES:])


class ReplayWindow:
    """Sequence numbers seen from one sender: the highest and a bitmap of the
    :data:`REPLAY_WINDOW` below it (as IPsec and DTLS do)."""

    def __init__(self):
        self.top = -1
        self.bits = 0

    def fresh(self, seq: int) -> bool:
        """Would ``seq`` be new (no state changes)?"""
        if seq > self.top:
            return True
        back = self.top - seq
        return back < REPLAY_WINDOW and not (self.bits >> back) & 1

    def commit(self, seq: int) -> None:
        """Mark ``seq`` seen (call only after the frame verified and was :meth:`fresh`)."""
        if seq > self.top:
            shift = seq - self.top
            self.bits = ((self.bits << shift) | 1) & ((1 << REPLAY_WINDOW) - 1) if shift < REPLAY_WINDOW else 1
            self.top = seq
        else:
            self.bits |= 1 << (self.top - seq)


class Verifier:
    """Checks datagrams from known senders and keeps one replay window per sender.

    ``senders``: the ids this side accepts frames from; ``kinds``: the
    frame types it accepts.  :meth:`check` returns the :class:`Frame` (and
    what ``validate`` made of it) or raises :class:`WireError`; the replay
    window changes only when it returns.
    """

    def __init__(self, key: bytes, senders, kinds):
        self.key = key
        self.senders = frozenset(int(s) for s in senders)
        self.kinds = frozenset(kinds)
        self.windows = {s: ReplayWindow() for s in self.senders}

    def check(self, data: bytes, validate=None):
        """``(frame, validate(frame))``; ``validate`` (payload, step) runs after
        the tag and replay checks and before the window is committed."""
        frame = parse_frame(self.key, data)
        if frame.sender not in self.senders or frame.kind not in self.kinds:
            raise WireError("sender", f"a {TYPES[frame.kind]} frame from sender {frame.sender} is not expected here")
        window = self.windows[frame.sender]
        if not window.fresh(frame.seq):
            raise WireError("replay", f"sequence {frame.seq} of sender {frame.sender} was seen or is too old")
        value = validate(frame) if validate is not None else None
        window.commit(frame.seq)
        return frame, value


# --- payloads -----------------------------------------------------------------------------------------------------

def encode_observation(observation, sets: int | None = None, views: int | None = None,
                       counts: np.ndarray | None = None) -> bytes:
    """The payload of one agent's observation (no leading axes).

    First byte: ``kind << 4 | repeat flag (0x08) | depth``.
    :class:`SetObservation` ``labels`` ``(1 + 3 depth,)`` in ``-1..sets-1``:
    one nibble each (label + 1, 0 = off the map) when ``sets <= 15``, else
    one byte each.  :class:`ViewObservation`: a u16 bitmap of the seen tiles
    and one view-table row per tile, u16 when the table has at most 65,536
    rows (``views``), u32 otherwise; then, when ``counts`` ``(1 + 3 depth,)``
    is given (how often the broadcaster had seen each image before, for the
    ``sensing.repeats`` rule), one u8 each, saturated at 255.
    """
    depth = int(observation.depth)
    if not 0 <= depth <= 3:
        raise ValueError(f"adjacent depth must lie in 0..3, got {depth}")
    n = 1 + 3 * depth
    if isinstance(observation, SetObservation):
        labels = np.asarray(observation.labels, dtype=np.int64).reshape(-1)
        if labels.shape != (n,):
            raise ValueError(f"a depth-{depth} observation has {n} labels, got {labels.shape}")
        if labels.min() < -1 or labels.max() > 253:
            raise ValueError("set labels must lie in -1..253")
        code = labels + 1
        if sets is not None and sets <= 15:
            padded = np.append(code, 0) if n % 2 else code
            packed = (padded[0::2] << 4) | padded[1::2]
            return bytes([OBS_SET_NIBBLE << 4 | depth]) + bytes(packed.astype(np.uint8))
        return bytes([OBS_SET_BYTE << 4 | depth]) + bytes(code.astype(np.uint8))
    if isinstance(observation, ViewObservation):
        view = np.asarray(observation.view, dtype=np.int64).reshape(-1)
        seen = np.asarray(observation.seen, dtype=bool).reshape(-1)
        if view.shape != (n,) or seen.shape != (n,):
            raise ValueError(f"a depth-{depth} observation has {n} views, got {view.shape}")
        mask = int(np.sum(seen.astype(np.int64) << np.arange(n)))
        short = views is not None and views <= 2 ** 16
        kind = OBS_VIEW16 if short else OBS_VIEW
        rows = np.where(seen, view, 0).astype(">u2" if short else ">u4").tobytes()
        flag = REPEAT_FLAG if counts is not None else 0
        tail = b""
        if counts is not None:
            tail = bytes(np.clip(np.asarray(counts, dtype=np.int64).reshape(n), 0, 255).astype(np.uint8))
        return bytes([kind << 4 | flag | depth]) + struct.pack(">H", mask) + rows + tail
    raise ValueError(f"no wire encoding for {type(observation).__name__}")


def decode_observation(payload: bytes, sets: int | None = None, views: int | None = None,
                       with_counts: bool = False):
    """Inverse of :func:`encode_observation`; checks labels against ``sets``
    and view rows against ``views`` (raises :class:`WireError` "payload").
    With ``with_counts``: ``(observation, counts or None)``."""
    if not payload:
        raise WireError("payload", "empty observation")
    kind, flag, depth = payload[0] >> 4, payload[0] & 0x0C, payload[0] & 0x03
    n = 1 + 3 * depth
    body = payload[1:]
    counts = None
    if kind in (OBS_SET_NIBBLE, OBS_SET_BYTE):
        if flag:
            raise WireError("payload", "flags on a set observation")
        if kind == OBS_SET_NIBBLE:
            if len(body) != (n + 1) // 2:
                raise WireError("payload", f"{len(body)} bytes for {n} packed labels")
            b = np.frombuffer(body, dtype=np.uint8).astype(np.int64)
            code = np.stack([b >> 4, b & 0x0F], axis=-1).reshape(-1)[:n]
        else:
            if len(body) != n:
                raise WireError("payload", f"{len(body)} bytes for {n} labels")
            code = np.frombuffer(body, dtype=np.uint8).astype(np.int64)
        labels = code - 1
        if sets is not None and labels.max() >= sets:
            raise WireError("payload", f"set label {int(labels.max())} outside 0..{sets - 1}")
        observation = SetObservation(labels, depth)
    elif kind in (OBS_VIEW, OBS_VIEW16):
        if flag & ~REPEAT_FLAG:
            raise WireError("payload", "unknown observation flags")
        width = 2 if kind == OBS_VIEW16 else 4
        need = 2 + width * n + (n if flag else 0)
        if len(body) != need:
            raise WireError("payload", f"{len(body)} bytes for {n} views, expected {need}")
        (mask,) = struct.unpack_from(">H", body)
        if mask >> n:
            raise WireError("payload", "seen bitmap marks tiles beyond the depth")
        seen = ((mask >> np.arange(n)) & 1).astype(bool)
        view = np.frombuffer(body, dtype=">u2" if width == 2 else ">u4", count=n, offset=2).astype(np.int64)
        if views is not None and view.max() >= views:
            raise WireError("payload", f"view row {int(view.max())} outside the table of {views}")
        if flag:
            counts = np.frombuffer(body, dtype=np.uint8, offset=2 + width * n).astype(np.int64)
        observation = ViewObservation(view, seen, depth)
    else:
        raise WireError("payload", f"unknown observation kind {kind}")
    return (observation, counts) if with_counts else observation


def encode_set_probs(set_probs: np.ndarray) -> bytes:
    """Set probabilities ``(M,)`` quantized to u16 (``round(P_m * 65535)``)."""
    p = np.asarray(set_probs, dtype=float).reshape(-1)
    if not (np.isfinite(p).all() and (p >= -1e-12).all()):
        raise ValueError("set probabilities must be finite and non-negative")
    return np.round(np.clip(p, 0.0, 1.0) * 65535).astype(">u2").tobytes()


def decode_set_probs(payload: bytes, sets: int) -> np.ndarray:
    """``(sets,)`` probabilities of a SETS payload, renormalized to sum one."""
    if len(payload) != 2 * sets:
        raise WireError("payload", f"{len(payload)} bytes for {sets} set probabilities")
    q = np.frombuffer(payload, dtype=">u2").astype(float)
    total = q.sum()
    if total <= 0:
        raise WireError("payload", "set probabilities are all zero")
    return q / total


def encode_step(odometry: int | None, observation, sets: int | None = None, views: int | None = None) -> bytes:
    """STEP payload: odometry report i16 (-1 = none), then the observation."""
    return struct.pack(">h", -1 if odometry is None else int(odometry)) + encode_observation(observation, sets, views)


def decode_step(payload: bytes, sets: int | None = None, views: int | None = None, moves: int | None = None):
    """(odometry or None, observation) of a STEP payload."""
    if len(payload) < 3:
        raise WireError("payload", "short step payload")
    (odo,) = struct.unpack_from(">h", payload)
    if odo < -1 or (moves is not None and odo >= moves):
        raise WireError("payload", f"odometry report {odo} outside 0..{(moves or 1) - 1}")
    return (None if odo == -1 else odo), decode_observation(payload[2:], sets, views)


def encode_plan(u: float) -> bytes:
    """PLAN payload: the tie-break uniform of the step, float64 in [0, 1)."""
    u = float(u)
    if not 0.0 <= u < 1.0:
        raise ValueError(f"a tie-break uniform must lie in [0, 1), got {u}")
    return struct.pack(">d", u)


def decode_plan(payload: bytes) -> float:
    """The tie-break uniform of a PLAN payload; raises :class:`WireError` "payload"."""
    if len(payload) != 8:
        raise WireError("payload", f"plan of {len(payload)} bytes, expected 8")
    (u,) = struct.unpack(">d", payload)
    if not 0.0 <= u < 1.0:  # NaN fails too
        raise WireError("payload", f"tie-break uniform {u} outside [0, 1)")
    return u


def encode_command(move: int) -> bytes:
    """COMMAND payload: the body-frame move index the agent chose, i16."""
    move = int(move)
    if not 0 <= move < 2 ** 15:
        raise ValueError(f"a commanded move must be a move index >= 0, got {move}")
    return struct.pack(">h", move)


def decode_command(payload: bytes, moves: int) -> int:
    """The move index of a COMMAND payload, checked against the ``moves`` of the
    motion model; raises :class:`WireError` "payload"."""
    if len(payload) != 2:
        raise WireError("payload", f"command of {len(payload)} bytes, expected 2")
    (move,) = struct.unpack(">h", payload)
    if not 0 <= move < moves:
        raise WireError("payload", f"commanded move {move} outside 0..{moves - 1}")
    return move


def encode_report(accepted_ids, rejected: dict[str, int], belief: np.ndarray) -> bytes:
    """REPORT payload: accepted delivery ids (u8 count, u32 each), rejections
    per reason of :data:`REASONS` (u32 each), then the belief as float64 (scored by the emulator)."""
    ids = list(accepted_ids)
    if len(ids) > 255:
        raise ValueError("at most 255 accepted deliveries per step")
    return (struct.pack(f">B{len(ids)}I", len(ids), *ids)
            + struct.pack(f">{len(REASONS)}I", *(min(int(rejected.get(r, 0)), 2 ** 32 - 1) for r in REASONS))
            + np.ascontiguousarray(belief, dtype="<f8").tobytes())


def decode_report(payload: bytes, states: int):
    """(accepted ids, rejections by reason, belief ``(states,)``) of a REPORT payload."""
    if not payload:
        raise WireError("payload", "empty report")
    n = payload[0]
    need = 1 + 4 * n + 4 * len(REASONS) + 8 * states
    if len(payload) != need:
        raise WireError("payload", f"report of {len(payload)} bytes, expected {need}")
    ids = list(struct.unpack_from(f">{n}I", payload, 1))
    counts = struct.unpack_from(f">{len(REASONS)}I", payload, 1 + 4 * n)
    belief = np.frombuffer(payload, dtype="<f8", offset=1 + 4 * n + 4 * len(REASONS)).copy()
    if not (np.isfinite(belief).all() and (belief >= 0).all() and abs(belief.sum() - 1) < 1e-6):
        raise WireError("payload", "the reported belief is not a distribution")
    return ids, dict(zip(REASONS, counts)), belief


def wrap(delivery_id: int, distance: float, frame: bytes) -> bytes:
    """What the emulated radio hands a listener: a delivery id (bookkeeping),
    the range its ranging hardware measured (float64, tiles), then the frame as it was on the air."""
    return ENVELOPE.pack(delivery_id, distance) + bytes(frame)


def unwrap(data: bytes) -> tuple[int, float, bytes]:
    """Inverse of :func:`wrap`; raises :class:`WireError` "envelope"."""
    if len(data) < ENVELOPE.size:
        raise WireError("envelope", f"{len(data)} bytes, shorter than the radio envelope")
    delivery_id, distance = ENVELOPE.unpack_from(data)
    if not np.isfinite(distance):  # a noisy range may be negative (bounded noise around 0)
        raise WireError("envelope", f"measured range {distance}")
    return delivery_id, float(distance), bytes(data[ENVELOPE.size:])
