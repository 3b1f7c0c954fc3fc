"""The datagram format of the runtime: encode, decode, and count what is rejected.

Layout (big-endian, no padding)::

    offset  bytes  field
    0       2      magic  b"MH"
    2       1      version (1)
    3       1      kind    (1 estimate, 2 sample request, 3 sample reply)
    4       1      flags   (bit 0: a 32-byte HMAC-SHA256 tag follows the payload)
    5       2      sender  (agent index; 65535 for the plant)
    7       2      receiver (agent index; 65535 for the plant)
    9       8      seq     (unsigned; estimate: the exchange round, request/reply: the step)
    17      8      send time (float64, Unix seconds of the sender's clock)
    25      2      count   (number of float64 values)
    27      8*count payload (float64)
    ...     32     tag     HMAC-SHA256(key, every byte before it), when flags bit 0

:func:`decode` either returns a :class:`Message` or raises :class:`DecodeError`
whose ``reason`` is one of :data:`REASONS`; :class:`Rejections` counts them.
Nothing a datagram contains can raise anything else.
"""

from __future__ import annotations

import hmac
import math
import struct
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..exceptions import MultihopError

__all__ = [
    "HEADER",
    "KIND_ESTIMATE",
    "KIND_REPLY",
    "KIND_REQUEST",
    "MAX_VALUES",
    "PLANT",
    "REASONS",
    "TAG_BYTES",
    "UDP_IP_BYTES",
    "VERSION",
    "DecodeError",
    "Message",
    "Rejections",
    "decode",
    "encode",
    "estimate_bits_per_second",
    "wire_bytes",
]

MAGIC = b"MH"
VERSION = 1
KIND_ESTIMATE, KIND_REQUEST, KIND_REPLY = 1, 2, 3
KINDS = (KIND_ESTIMATE, KIND_REQUEST, KIND_REPLY)
#: sender / receiver index of the plant process
PLANT = 0xFFFF
FLAG_TAG = 0x01
HEADER = struct.Struct(">2sBBBHHQdH")
TAG_BYTES = 32
#: most float64 values a datagram may carry (keeps every datagram below 64 KiB)
MAX_VALUES = 4096
#: UDP (8) and IPv4 (20) header bytes in front of every datagram on the wire
UDP_IP_BYTES = 28


def wire_bytes(count: int, tagged: bool) -> int:
    """Bytes one datagram of ``count`` values takes on the wire: UDP/IP, header, payload, tag.

    Examples
    --------
    >>> wire_bytes(4, tagged=True), wire_bytes(4, tagged=False)   # an estimate, paper example
    (119, 87)
    """
    return UDP_IP_BYTES + HEADER.size + 8 * int(count) + (TAG_BYTES if tagged else 0)


def estimate_bits_per_second(n: int, edges: int, period: float, tagged: bool = True) -> float:
    """The exchange's traffic: one estimate (``n`` values) per edge every ``period``.

    The figure ``multihop compare`` reports for the hybrid observer and ``multihop run``
    measures (:func:`wire_bytes` of what the agents send).

    Examples
    --------
    >>> estimate_bits_per_second(4, 4, 0.1)
    38080.0
    """
    return edges * 8.0 * wire_bytes(n, tagged) / period

#: every reason a datagram can be rejected for, in the order they are checked
REASONS = (
    "rate",             # over the per-sender rate limit (checked first, before decoding)
    "truncated",        # shorter than the header
    "foreign",          # wrong magic bytes: not a multihop datagram
    "version",          # another protocol version
    "kind",             # unknown message kind
    "flags",            # unknown flag bits
    "oversized",        # longer than the header, payload and tag announce, or too many values
    "length",           # shorter than the header, payload and tag announce
    "unauthenticated",  # no tag, but this deployment uses a key (or a tag but no key)
    "bad-tag",          # the HMAC tag does not match
    "non-finite",       # NaN or infinite send time or payload
    "sender",           # not a sender this receiver accepts
    "receiver",         # addressed to another receiver
    "dimension",        # payload of the wrong size for its kind
    "stale",            # sequence number not above the last accepted one (replay, duplicate,
                        # reordered)
    "late",             # an estimate for a round whose jump was already applied
    "future",           # an estimate for a round too far ahead of the receiver's clock
    "internal",         # a bug while handling it (counted; the agent keeps running)
)


class DecodeError(MultihopError, ValueError):
    """A datagram was rejected; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"datagram rejected ({reason}){': ' + detail if detail else ''}")
        self.reason = reason


@dataclass(frozen=True)
class Message:
    """One decoded datagram.

    Attributes
    ----------
    kind : int
        :data:`KIND_ESTIMATE`, :data:`KIND_REQUEST` or :data:`KIND_REPLY`.
    sender, receiver : int
        Agent indices (scenario order), :data:`PLANT` for the plant.
    seq : int
        Sequence number (estimates: the exchange round; requests, replies: the step).
    send_time : float
        Unix time of the sender's clock when it was sent (the plant: when it sampled).
    values : ndarray, shape (count,)
        The estimate ``xhat_j`` (n values) or the sample ``y_i`` (m_i values).
    """

    kind: int
    sender: int
    receiver: int
    seq: int
    send_time: float
    values: np.ndarray


def encode(msg: Message, key: bytes | None = None) -> bytes:
    """Serialise ``msg``; with ``key`` append its HMAC-SHA256 tag.

    Examples
    --------
    >>> m = Message(KIND_ESTIMATE, 0, 1, 7, 12.5, np.array([1.0, -2.0]))
    >>> data = encode(m, b"secret")
    >>> len(data) == HEADER.size + 2 * 8 + TAG_BYTES
    True
    >>> back = decode(data, b"secret")
    >>> back.seq, back.values.tolist()
    (7, [1.0, -2.0])
    >>> decode(data[:-1], b"secret")
    Traceback (most recent call last):
    ...
    multihop.runtime.codec.DecodeError: datagram rejected (length): 74 bytes; expected 75
    """
    values = np.ascontiguousarray(msg.values, dtype=">f8").reshape(-1)
    if values.size > MAX_VALUES:
        raise ValueError(f"a datagram carries at most {MAX_VALUES} values; got {values.size}")
    flags = FLAG_TAG if key else 0
    body = HEADER.pack(MAGIC, VERSION, msg.kind, flags, msg.sender, msg.receiver, msg.seq,
                       msg.send_time, values.size) + values.tobytes()
    if key:
        body += hmac.digest(key, body, "sha256")      # the one-shot C path
    return body


def decode(data: bytes, key: bytes | None = None) -> Message:
    """Parse and check one datagram (format, size, tag, finiteness).

    Checks that need the receiver's state (sender, dimension, sequence) are
    left to the receiver, which raises :class:`DecodeError` with the reasons
    of :data:`REASONS` as well.

    Raises
    ------
    DecodeError
        With ``reason`` naming the first check that failed.
    """
    if len(data) < HEADER.size:
        raise DecodeError("truncated", f"{len(data)} bytes; the header has {HEADER.size}")
    magic, version, kind, flags, sender, receiver, seq, send_time, count = \
        HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DecodeError("foreign", f"magic {magic!r}")
    if version != VERSION:
        raise DecodeError("version", f"version {version}; this is version {VERSION}")
    if kind not in KINDS:
        raise DecodeError("kind", f"kind {kind}")
    if flags & ~FLAG_TAG:
        raise DecodeError("flags", f"flags {flags:#x}")
    tagged = bool(flags & FLAG_TAG)
    expected = HEADER.size + 8 * count + (TAG_BYTES if tagged else 0)
    if count > MAX_VALUES or len(data) > expected:
        raise DecodeError("oversized", f"{len(data)} bytes; expected {expected}")
    if len(data) < expected:
        raise DecodeError("length", f"{len(data)} bytes; expected {expected}")
    if tagged != bool(key):
        raise DecodeError("unauthenticated", "tag present but no key" if tagged
                          else "no tag but a key is configured")
    if key:
        body, tag = data[:-TAG_BYTES], data[-TAG_BYTES:]
        if not hmac.compare_digest(hmac.digest(key, body, "sha256"), tag):
            raise DecodeError("bad-tag")
    values = np.frombuffer(data, dtype=">f8", count=count, offset=HEADER.size).astype(float)
    if not math.isfinite(send_time) or not np.isfinite(values).all():
        raise DecodeError("non-finite")
    return Message(kind, sender, receiver, seq, send_time, values)


class Rejections:
    """Counts of rejected datagrams by reason.

    Examples
    --------
    >>> r = Rejections()
    >>> r.add(DecodeError("foreign")); r.add(DecodeError("foreign")); r.total
    2
    >>> r.as_dict()
    {'foreign': 2}
    """

    def __init__(self) -> None:
        self._c: Counter[str] = Counter()

    def add(self, err: DecodeError) -> None:
        """Count one rejection."""
        self._c[err.reason] += 1

    @property
    def total(self) -> int:
        """All rejections so far."""
        return sum(self._c.values())

    def as_dict(self) -> dict[str, int]:
        """Reason -> count, in the order of :data:`REASONS`."""
        return {r: self._c[r] for r in REASONS if self._c[r]}
