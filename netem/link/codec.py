"""Versioned binary codec for the datagrams master and slave exchange.

Pure functions and plain objects only: no sockets, no clocks. The wire format
(all integers little-endian) is documented byte by byte in docs/link.md:

    off  size  field
      0     4  magic  b"TPLK"
      4     1  version (1)
      5     1  kind (Kind)
      6     1  flags (HAS_TRUTH | TAGGED | HAS_ECHO)
      7     1  count: number of float64 values (0..MAX_VALUES)
      8     8  session id (u64, random per process start)
     16     8  sequence number (u64, per session, starts at 1)
     24     8  sample time ns (i64, sender's clock)
     32     8  send time ns (i64, sender's clock)
     40     8  echo send time ns (i64): the peer's send time of the last datagram we accepted
     48     8  echo hold ns (i64): how long we held it (our send time - our receive time)
     56  8*n   values (float64)
      .  8*n   truth (float64), only if HAS_TRUTH
      .    32  nonces: initiator's (16) then responder's (16), only if HAS_NONCES (HELLO, CHALLENGE)
      .    16  tag: HMAC-SHA256(key, everything before the tag)[:16], only if TAGGED

Decoding is two steps so a receiver can spend the HMAC last: :func:`parse_header`
makes the cheap checks (size, magic, version, kind, flags, length) and
:func:`open_body` checks the tag with the key the receiver chose for that
kind and session, then the values. A decoder with a key rejects untagged and
wrongly tagged datagrams; a decoder without a key ignores a tag (it cannot
check it). Every rejection is a :class:`DecodeError` whose ``cause`` is one of
:data:`CAUSES`.
"""
from __future__ import annotations

import enum
import hashlib
import hmac
import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = [
    "MAGIC", "VERSION", "Kind", "HANDSHAKE_KINDS", "HAS_TRUTH", "TAGGED", "HAS_ECHO", "HAS_NONCES",
    "HEADER", "HEADER_SIZE", "NONCE_SIZE", "TAG_SIZE", "MAX_VALUES", "MAX_DATAGRAM", "CAUSES",
    "DecodeError", "Header", "Message", "encode", "decode", "parse_header", "open_body", "Decoder", "Tagger",
]

MAGIC = b"TPLK"
VERSION = 2          # 2: HAS_NONCES and CHALLENGE (the keyed handshake, docs/link.md)


class Kind(enum.IntEnum):
    """Message kinds (docs/link.md). HELLO opens a session: the initiator's nonce. CHALLENGE is
    the responder's answer: both nonces; with a key, session keys are derived from them and the
    responder pairs only when data tagged with those keys arrives. BYE ends a session. MODEL: the
    parameters of the model the sender's predictor uses (a self-calibrating slave's, for the master's
    command replica; predict.selfcal.dynamics_vector)."""
    MOTION = 1
    FORCE = 2
    HEARTBEAT = 3
    HELLO = 4
    BYE = 5
    CHALLENGE = 6
    MODEL = 7


#: kinds tagged with the handshake key (all others with the session's keys)
HANDSHAKE_KINDS = frozenset((Kind.HELLO, Kind.CHALLENGE))


_KINDS = frozenset(int(k) for k in Kind)
_KIND_OF = tuple(Kind(i) if i in _KINDS else None for i in range(256))   # u8 -> Kind, without Enum lookup cost

HAS_TRUTH = 0x01   # a truth block (same count as values) follows the values
TAGGED = 0x02      # a 16-byte HMAC-SHA256 tag ends the datagram
HAS_ECHO = 0x04    # echo fields are meaningful
HAS_NONCES = 0x08  # a 32-byte nonce block (initiator's, responder's) follows the values
_KNOWN_FLAGS = HAS_TRUTH | TAGGED | HAS_ECHO | HAS_NONCES

HEADER = struct.Struct("<4sBBBBQQqqqq")
HEADER_SIZE = HEADER.size          # 56
TAG_SIZE = 16
NONCE_SIZE = 16
MAX_VALUES = 64
MAX_DATAGRAM = HEADER_SIZE + 2 * 8 * MAX_VALUES + TAG_SIZE   # 1096 bytes, below any MTU-ish limit
_U64 = (1 << 64) - 1
_I64_MIN, _I64_MAX = -(1 << 63), (1 << 63) - 1

#: every cause a DecodeError can carry, in the order the checks run
CAUSES = ("short", "oversize", "magic", "version", "kind", "flags", "length",
          "untagged", "tag", "nonfinite")


class DecodeError(ValueError):
    """A datagram that is not a valid message. ``cause`` is one of :data:`CAUSES`."""

    def __init__(self, cause: str, detail: str):
        super().__init__(f"{cause}: {detail}")
        self.cause = cause


@dataclass(slots=True)
class Message:
    """One decoded datagram. Times are integer ns on the *sender's* clock (use
    ``Link.to_local_ns`` to convert). ``truth`` is ground truth carried only because
    this is a simulation: for evaluation, never for prediction."""
    kind: Kind
    session: int
    seq: int
    sample_time_ns: int
    send_time_ns: int
    values: np.ndarray
    truth: np.ndarray | None = None
    echo_send_ns: int | None = None    # peer's echo of our send time (None if HAS_ECHO unset)
    echo_hold_ns: int = 0
    flags: int = 0
    recv_time_ns: int | None = None    # set by Link: local clock when the datagram was read
    addr: tuple | None = None          # set by Link: source address
    nonces: bytes | None = None        # HELLO / CHALLENGE: initiator's nonce + responder's (32 bytes)


class Tagger:
    """HMAC-SHA256 truncated to 16 bytes (the standard library's hmac; the key schedule
    is done once and copied per datagram)."""

    __slots__ = ("_mac",)

    def __init__(self, key: bytes):
        if not isinstance(key, (bytes, bytearray)):
            raise TypeError(f"key must be bytes, got {type(key).__name__}; load it with netem.link.keys.load_key(path)")
        if len(key) < 16:
            raise ValueError(f"key is {len(key)} bytes; use at least 16 (python -m netem keygen makes 32)")
        self._mac = hmac.new(bytes(key), digestmod=hashlib.sha256)

    def tag(self, data) -> bytes:
        m = self._mac.copy()
        m.update(data)
        return m.digest()[:TAG_SIZE]


def _tagger(key) -> Tagger | None:
    if key is None:
        return None
    if isinstance(key, Tagger):
        return key
    return Tagger(key)


def _as_f64(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype="<f8")
    if a.ndim == 0:
        a = a.reshape(1)
    elif a.ndim != 1:
        a = a.reshape(-1)
    return a


def encode(msg: Message, key: bytes | Tagger | None = None) -> bytes:
    """Encode ``msg`` (its kind, session, seq, times, echo fields, values, truth).

    Raises ValueError with the reason for values the receiver would reject (NaN/inf,
    more than MAX_VALUES, truth of another length, fields out of range), so a sender
    never puts an undecodable datagram on the wire. ``key`` tags the datagram."""
    values = _as_f64(msg.values, "values")
    n = values.shape[0]
    if n > MAX_VALUES:
        raise ValueError(f"{n} values in one datagram; the codec carries at most {MAX_VALUES}")
    flags = 0
    if msg.truth is not None:
        truth = _as_f64(msg.truth, "truth")
        if truth.shape[0] != n:
            raise ValueError(f"truth has {truth.shape[0]} values but values has {n}; they must match")
        payload = values.tobytes() + truth.tobytes()
        flags |= HAS_TRUTH
        check = all(map(_isfinite, values.tolist())) and all(map(_isfinite, truth.tolist()))
    else:
        payload = values.tobytes()
        check = all(map(_isfinite, values.tolist()))
    if not check:
        raise ValueError("values or truth contain NaN or inf; clamp or drop the sample before sending "
                         "(the receiver would reject it as 'nonfinite')")
    kind = msg.kind
    if kind not in _KINDS:
        raise ValueError(f"unknown message kind {msg.kind!r}; use netem.link.codec.Kind")
    echo_send = msg.echo_send_ns
    if echo_send is not None:
        flags |= HAS_ECHO
    else:
        echo_send = 0
    if msg.nonces is not None:
        if len(msg.nonces) != 2 * NONCE_SIZE:
            raise ValueError(f"nonces must be {2 * NONCE_SIZE} bytes (initiator's + responder's), got {len(msg.nonces)}")
        payload += bytes(msg.nonces)
        flags |= HAS_NONCES
    tagger = _tagger(key)
    if tagger is not None:
        flags |= TAGGED
    try:
        head = HEADER.pack(MAGIC, VERSION, kind, flags, n, msg.session, msg.seq, msg.sample_time_ns, msg.send_time_ns, echo_send, msg.echo_hold_ns)
    except struct.error as e:
        raise ValueError(f"header field out of range ({e}): session and seq are u64, times are i64 ns") from None
    data = head + payload
    if len(data) + (TAG_SIZE if tagger is not None else 0) > MAX_DATAGRAM:
        raise ValueError(f"{len(data)} bytes before the tag: a datagram is at most {MAX_DATAGRAM} bytes")
    if tagger is not None:
        data += tagger.tag(data)
    return data


class Header(NamedTuple):
    """What the cheap checks of :func:`parse_header` read; ``body`` is the size before the tag."""
    kind: Kind
    flags: int
    count: int
    session: int
    seq: int
    sample_time_ns: int
    send_time_ns: int
    echo_send_ns: int
    echo_hold_ns: int
    body: int


def parse_header(data) -> Header:
    """The header, after the checks that cost no cryptography: size, magic, version, kind,
    flags and length (DecodeError with their cause)."""
    size = len(data)
    if size < HEADER_SIZE:
        raise DecodeError("short", f"{size} bytes, header needs {HEADER_SIZE}")
    if size > MAX_DATAGRAM:
        raise DecodeError("oversize", f"{size} bytes, at most {MAX_DATAGRAM}")
    magic, version, kind, flags, n, session, seq, t_sample, t_send, echo_send, echo_hold = \
        HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DecodeError("magic", f"magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise DecodeError("version", f"version {version}, this build speaks {VERSION}")
    kind_ = _KIND_OF[kind]
    if kind_ is None:
        raise DecodeError("kind", f"unknown kind {kind}")
    if flags & ~_KNOWN_FLAGS:
        raise DecodeError("flags", f"unknown flag bits {flags & ~_KNOWN_FLAGS:#x}")
    if n > MAX_VALUES:
        raise DecodeError("oversize", f"{n} values, at most {MAX_VALUES}")
    body = HEADER_SIZE + 8 * (2 * n if flags & HAS_TRUTH else n) + (2 * NONCE_SIZE if flags & HAS_NONCES else 0)
    expected = body + TAG_SIZE if flags & TAGGED else body
    if size != expected:
        raise DecodeError("length", f"{size} bytes, header says {expected}")
    return Header(kind_, flags, n, session, seq, t_sample, t_send, echo_send, echo_hold, body)


def open_body(data, head: Header, tagger: "Tagger | None") -> Message:
    """The message, once the tag checks with ``tagger`` (None: no key, a tag is ignored) and
    every value is finite (DecodeError 'untagged', 'tag' or 'nonfinite')."""
    flags, n, body = head.flags, head.count, head.body
    if tagger is not None:
        if not flags & TAGGED:
            raise DecodeError("untagged", "a key is configured but the datagram carries no tag")
        mv = memoryview(data)
        if not hmac.compare_digest(tagger.tag(mv[:body]), mv[body:]):
            raise DecodeError("tag", "tag does not match (wrong key or altered datagram)")
    nv = 2 * n if flags & HAS_TRUTH else n
    if nv:
        payload = np.frombuffer(data, dtype="<f8", count=nv, offset=HEADER_SIZE)
        if not all(map(_isfinite, payload.tolist())):
            raise DecodeError("nonfinite", "NaN or inf in values/truth")
        if flags & HAS_TRUTH:
            values, truth = payload[:n], payload[n:]
        else:
            values, truth = payload, None
    else:
        values = _EMPTY
        truth = _EMPTY if flags & HAS_TRUTH else None
    nonces = None
    if flags & HAS_NONCES:
        start = HEADER_SIZE + 8 * nv
        nonces = bytes(data[start:start + 2 * NONCE_SIZE])
    return Message(head.kind, head.session, head.seq, head.sample_time_ns, head.send_time_ns, values, truth,
                   head.echo_send_ns if flags & HAS_ECHO else None, head.echo_hold_ns, flags, nonces=nonces)


class Decoder:
    """Decode datagrams with one key (tags required and checked) or without.

    ``decode(data)`` returns a :class:`Message` or raises :class:`DecodeError`;
    the checks run in the order of :data:`CAUSES`, so a stranger's datagram never
    reaches the value check. (The link picks a key per kind and session instead:
    :func:`parse_header` then :func:`open_body`.)"""

    __slots__ = ("_tagger",)

    def __init__(self, key: bytes | Tagger | None = None):
        self._tagger = _tagger(key)

    @property
    def keyed(self) -> bool:
        return self._tagger is not None

    def decode(self, data) -> Message:
        return open_body(data, parse_header(data), self._tagger)

    __call__ = decode


_EMPTY = np.zeros(0)
_EMPTY.flags.writeable = False
# math.isfinite over tolist(): exact, warning-free (no FP flags raised), fastest for a few values
_isfinite = math.isfinite


def decode(data, key: bytes | Tagger | None = None) -> Message:
    """One-shot decode; for many datagrams keep a :class:`Decoder` (it precomputes the key)."""
    return Decoder(key).decode(data)


def bench(number: int = 50_000, repeat: int = 5) -> list[dict]:
    """Micro-benchmark of encode/decode (µs per call, best of ``repeat``): ``python -m netem.link.codec``."""
    import timeit
    tagger = Tagger(bytes(range(32)))
    rows = []
    for key, kname in ((None, "no key"), (tagger, "key")):
        for n, with_truth in ((3, True), (4, True), (4, False)):
            m = Message(Kind.FORCE, 1, 1, 10, 20, np.arange(float(n)), np.ones(n) if with_truth else None, 5, 6)
            d, data = Decoder(key), encode(m, key)
            enc = min(timeit.repeat(lambda: encode(m, key), number=number, repeat=repeat)) / number * 1e6
            dec = min(timeit.repeat(lambda: d.decode(data), number=number, repeat=repeat)) / number * 1e6
            rows.append({"key": kname, "values": n, "truth": with_truth, "bytes": len(data),
                         "encode_us": enc, "decode_us": dec})
    return rows


if __name__ == "__main__":
    for r in bench():
        print(f"{r['key']:6s} {r['values']} values{' + truth' if r['truth'] else '        '} "
              f"{r['bytes']:4d} B  encode {r['encode_us']:.2f} us  decode {r['decode_us']:.2f} us")
