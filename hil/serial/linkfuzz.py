"""Fuzz streams for the serial link: valid frames with random, truncated, duplicated, bit-flipped
and lost copies on the wire, and the oracle that judges what a receiver delivered.

Used by ``tests/serial/test_link_framing.py`` (the Python :class:`~hil.serial.stream.StreamDecoder`),
``tests/serial/test_clink.py`` (the C parser of ``firmware_model/c/link``, natively) and by
``benchmarks/bench_pil.py``.

One stream = ``n`` frames of one sender (seq counting up modulo 256, random type, ack and
payload of 0..64 bytes), each put on the wire after one mutation drawn from :data:`MUTATIONS`:

==============  =========================================================================
``clean``       the frame as encoded
``drop_last``   the last byte before the closing delimiter lost (the link-version-1 defect)
``truncate``    cut at a random point (the rest of the frame lost)
``duplicate``   the frame, then a replay of one of the last 31 frames sent (within the window)
``bitflip``     1 to 3 random bits of the encoded body flipped
``burst``       a random run of 2..12 body bytes replaced by random bytes
``drop_byte``   one random byte of the body lost
``insert``      one random byte inserted into the body
``garbage``     the frame, then 1..80 random bytes (a random block, maybe with zeros)
``lost``        nothing on the wire
==============  =========================================================================

The oracle (:func:`judge`) requires every delivered frame to be byte-for-byte the sent frame
with that sequence number, each at most once and in sending order: a frame that differs, a
replay delivered and a reordering all count as ``wrong``.  ``clean`` frames must be delivered
(``missed_clean`` counts those that were not: a receiver that drops everything fails too).
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field

from .framing import MAX_PAYLOAD, Frame, encode_frame
from .link import MessageType
from .stream import REPLAY_WINDOW, FrameEncoder

__all__ = ["MUTATIONS", "WEIGHTS", "FuzzStream", "make_stream", "Verdict", "judge"]

MUTATIONS = ("clean", "drop_last", "truncate", "duplicate", "bitflip", "burst", "drop_byte", "insert",
             "garbage", "lost")
#: relative weights of the mutations (the defect case and bit flips are the interesting ones)
WEIGHTS = (30, 12, 8, 10, 15, 5, 5, 5, 5, 5)
_TYPES = [int(t) for t in MessageType if t != MessageType.HELLO]


@dataclass
class FuzzStream:
    """A fuzzed byte stream and what was sent (see the module docstring)."""
    wire: bytes
    sent: list[Frame]
    mutation: list[str]                               # per sent frame
    counts: dict[str, int] = field(default_factory=dict)


def _payload(rng: random.Random) -> bytes:
    n = rng.choice((0, 1, 2, 4, 6, 7, 8, 8, 8, rng.randint(0, MAX_PAYLOAD)))
    if rng.random() < 0.2:                            # many zeros: exercises the COBS codes
        return bytes(rng.choice((0, 0, 0, rng.randint(1, 255))) for _ in range(n))
    return rng.randbytes(n)


def _mutate(rng: random.Random, w: bytes, kind: str) -> bytes:
    """One mutation of an encoded frame ``w`` (= 00 body 00)."""
    body = bytearray(w[1:-1])
    if kind == "drop_last":
        return b"\x00" + bytes(body[:-1]) + b"\x00"
    if kind == "truncate":
        return b"\x00" + bytes(body[:rng.randrange(len(body))])          # no closing delimiter
    if kind == "bitflip":
        for _ in range(rng.randint(1, 3)):
            body[rng.randrange(len(body))] ^= 1 << rng.randrange(8)
    elif kind == "burst":
        i = rng.randrange(len(body))
        k = rng.randint(2, 12)
        body[i:i + k] = rng.randbytes(k)
    elif kind == "drop_byte":
        del body[rng.randrange(len(body))]
    elif kind == "insert":
        body.insert(rng.randrange(len(body) + 1), rng.randrange(256))
    return b"\x00" + bytes(body) + b"\x00"


def make_stream(n: int, seed: int = 0, weights=WEIGHTS) -> FuzzStream:
    """``n`` frames of one sender, each mutated once (see the module docstring); deterministic in ``seed``."""
    rng = random.Random(seed)
    enc = FrameEncoder()
    out = bytearray()
    sent: list[Frame] = []
    wires: list[bytes] = []
    kinds = rng.choices(MUTATIONS, weights=weights, k=n)
    counts = dict.fromkeys(MUTATIONS, 0)
    for kind in kinds:
        enc.ack = rng.randrange(256)
        f = Frame(rng.choice(_TYPES), enc.seq, enc.ack, _payload(rng))
        enc.seq = (enc.seq + 1) & 0xFF
        w = encode_frame(f)
        sent.append(f)
        wires.append(w)
        counts[kind] += 1
        if kind == "lost":
            continue
        if kind in ("clean", "duplicate", "garbage"):
            out += w
            if kind == "duplicate":
                out += wires[-1 - rng.randrange(min(len(wires), REPLAY_WINDOW - 1))]
            elif kind == "garbage":
                out += rng.randbytes(rng.randint(1, 80))
            continue
        out += _mutate(rng, w, kind)
    return FuzzStream(bytes(out), sent, kinds, counts)


@dataclass
class Verdict:
    delivered: int = 0
    wrong: int = 0               # delivered frames that are not the sent frame (corrupted, replayed, reordered)
    missed_clean: int = 0        # clean frames not delivered
    examples: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.wrong == 0 and self.missed_clean == 0


def judge(stream: FuzzStream, delivered: list[Frame]) -> Verdict:
    """Compare what a receiver delivered with what was sent (see the module docstring)."""
    v = Verdict(delivered=len(delivered))
    sent = stream.sent
    j = -1                                           # index of the last delivered sent frame
    got = set()
    for f in delivered:
        k = j + 1 + ((f.seq - (j + 1)) & 0xFF)       # the next sent frame with this seq
        if k >= len(sent) or sent[k] != f:
            v.wrong += 1
            if len(v.examples) < 5:
                v.examples.append((k, f, sent[k] if k < len(sent) else None))
            continue
        got.add(k)
        j = k
    v.missed_clean = sum(1 for i, m in enumerate(stream.mutation) if m == "clean" and i not in got)
    return v
