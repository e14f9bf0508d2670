"""The mutation engine: random bytes and mutations of valid samples, seeded so runs repeat.

A :class:`Sample` is a valid input plus what the mutations need to know about its format: the
sync marker the parser searches for, and where its length or count fields sit. Text samples
(YAML, TOML, JSON, CARMEN lines) also get their numbers replaced by extreme ones.

Mutations (one to four per input): bit flips, a byte set to an interesting value, truncation,
a splice with another sample, repeated sync markers, a length field at an extreme, random
bytes inserted, a range deleted or duplicated, junk around the input.
"""

from __future__ import annotations

import random
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = ["Field", "Mutator", "Sample"]

_INTERESTING = (0x00, 0x01, 0x7F, 0x80, 0xFE, 0xFF)
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
# what a number in a text format is replaced by: extremes, non-finite, not-a-number
_EXTREME_NUMBERS = (
    b"0",
    b"-0",
    b"-1",
    b"1e999",
    b"-1e999",
    b"nan",
    b"inf",
    b"-inf",
    b"1e-320",
    b"2147483648",
    b"-9223372036854775809",
    b"18446744073709551616",
    b"9" * 400,
    b"9" * 5000,
    b"0.0000000000000000000001",
    b"0x10",
    b"1_000",
    b"true",
    b'"1"',
    b"[]",
)
# text fragments that upset parsers: brackets, quotes, comment marks, NUL, bad UTF-8, nesting
_TEXT_JUNK = (
    b"[",
    b"]",
    b"{",
    b"}",
    b'"',
    b"'",
    b"#",
    b":",
    b"=",
    b",",
    b"\n",
    b"\r",
    b"\t",
    b"\x00",
    b"\xff\xfe",
    b"\xc3",
    b"- ",
    b"[" * 2000,
    b"{" * 2000,
    b"\\u0000",
    b"\\ud800",
)


@dataclass(frozen=True, slots=True)
class Field:
    """A length or count field: ``size`` bytes at ``offset``, ``order`` "little" or "big"."""

    offset: int
    size: int
    order: str = "little"


@dataclass(frozen=True, slots=True)
class Sample:
    """A valid input of a parser, and what a mutation may aim at.

    ``repair``, when given, makes a mutated input pass the format's integrity check again
    (recomputes a CRC or checksum, re-frames a packet): applied to half the mutated inputs,
    so that the parser's logic behind the check gets fuzzed too, not only the check.
    """

    data: bytes
    sync: bytes = b""
    fields: tuple[Field, ...] = ()
    text: bool = False
    repair: Callable[[bytes, random.Random], bytes] | None = None


class Mutator:
    """``next()`` → one input: mostly a mutated sample, sometimes pure random bytes.

    ``max_size`` caps an input's length (a mutation that grows it past the cap is cut back).
    """

    def __init__(self, samples: Sequence[Sample], rng: random.Random, max_size: int = 4096) -> None:
        if not samples:
            raise ValueError("a mutator needs at least one sample")
        self.samples = list(samples)
        self.rng = rng
        self.max_size = max_size
        self._ops: tuple[Callable[[bytearray, Sample], None], ...] = (
            self._flip_bits,
            self._flip_bits,
            self._set_byte,
            self._truncate,
            self._splice,
            self._repeat_sync,
            self._length_extreme,
            self._length_extreme,
            self._insert_random,
            self._delete_range,
            self._duplicate_range,
            self._junk_around,
        )
        self._text_ops: tuple[Callable[[bytearray, Sample], None], ...] = (
            self._extreme_number,
            self._extreme_number,
            self._text_junk,
            self._drop_line,
            self._duplicate_line,
        )

    def next(self) -> bytes:
        rng = self.rng
        r = rng.random()
        if r < 0.04:
            return rng.randbytes(rng.randrange(0, 64 if rng.random() < 0.7 else self.max_size))
        sample = rng.choice(self.samples)
        buf = bytearray(sample.data)
        if r < 0.10:
            return bytes(buf)  # a valid sample now and then keeps the parser's state realistic
        if r < 0.16:  # several samples back to back, as a stream carries them
            for _ in range(rng.randrange(1, 4)):
                buf += rng.choice(self.samples).data
        for _ in range(rng.choice((1, 1, 1, 2, 2, 3, 4))):
            if sample.text and rng.random() < 0.5:
                rng.choice(self._text_ops)(buf, sample)
            else:
                rng.choice(self._ops)(buf, sample)
        if len(buf) > self.max_size:
            del buf[self.max_size :]
        if sample.repair is not None and rng.random() < 0.5:
            return sample.repair(bytes(buf), rng)
        return bytes(buf)

    # -- byte mutations ------------------------------------------------------------------------
    def _flip_bits(self, buf: bytearray, sample: Sample) -> None:
        if not buf:
            return
        for _ in range(self.rng.choice((1, 1, 2, 3, 8))):
            i = self.rng.randrange(len(buf))
            buf[i] ^= 1 << self.rng.randrange(8)

    def _set_byte(self, buf: bytearray, sample: Sample) -> None:
        if not buf:
            return
        choices = _INTERESTING + tuple(sample.sync[:1])
        buf[self.rng.randrange(len(buf))] = self.rng.choice(choices)

    def _truncate(self, buf: bytearray, sample: Sample) -> None:
        if not buf:
            return
        cut = self.rng.randrange(len(buf))
        if self.rng.random() < 0.8:
            del buf[cut:]
        else:
            del buf[:cut]

    def _splice(self, buf: bytearray, sample: Sample) -> None:
        other = self.rng.choice(self.samples).data
        head = self.rng.randrange(len(buf) + 1)
        tail = self.rng.randrange(len(other) + 1)
        buf[head:] = other[tail:]

    def _repeat_sync(self, buf: bytearray, sample: Sample) -> None:
        marker = sample.sync or bytes((self.rng.choice(_INTERESTING),))
        at = self.rng.randrange(len(buf) + 1)
        buf[at:at] = marker * self.rng.choice((1, 2, 3, 8, 64))

    def _length_extreme(self, buf: bytearray, sample: Sample) -> None:
        fields = [f for f in sample.fields if f.offset + f.size <= len(buf)]
        if not fields:
            self._set_byte(buf, sample)
            return
        f = self.rng.choice(fields)
        top = (1 << (8 * f.size)) - 1
        current = int.from_bytes(buf[f.offset : f.offset + f.size], f.order)  # type: ignore[arg-type]
        value = self.rng.choice(
            (0, 1, 2, top, top - 1, top >> 1, (top >> 1) + 1, current + 1, current - 1, len(buf))
        )
        value = min(max(value, 0), top)
        buf[f.offset : f.offset + f.size] = value.to_bytes(f.size, f.order)  # type: ignore[arg-type]

    def _insert_random(self, buf: bytearray, sample: Sample) -> None:
        at = self.rng.randrange(len(buf) + 1)
        buf[at:at] = self.rng.randbytes(self.rng.randrange(1, 17))

    def _delete_range(self, buf: bytearray, sample: Sample) -> None:
        if not buf:
            return
        at = self.rng.randrange(len(buf))
        del buf[at : at + self.rng.randrange(1, 17)]

    def _duplicate_range(self, buf: bytearray, sample: Sample) -> None:
        if not buf:
            return
        at = self.rng.randrange(len(buf))
        piece = buf[at : at + self.rng.randrange(1, 65)]
        buf[at:at] = piece * self.rng.choice((1, 2, 16))

    def _junk_around(self, buf: bytearray, sample: Sample) -> None:
        junk = self.rng.randbytes(self.rng.randrange(1, 33))
        if self.rng.random() < 0.5:
            buf[:0] = junk
        else:
            buf += junk

    # -- text mutations ------------------------------------------------------------------------
    def _extreme_number(self, buf: bytearray, sample: Sample) -> None:
        matches = list(_NUMBER.finditer(buf))
        if not matches:
            self._text_junk(buf, sample)
            return
        m = self.rng.choice(matches)
        buf[m.start() : m.end()] = self.rng.choice(_EXTREME_NUMBERS)

    def _text_junk(self, buf: bytearray, sample: Sample) -> None:
        at = self.rng.randrange(len(buf) + 1)
        buf[at:at] = self.rng.choice(_TEXT_JUNK)

    def _line_span(self, buf: bytearray) -> tuple[int, int]:
        at = self.rng.randrange(len(buf) + 1)
        start = buf.rfind(b"\n", 0, at) + 1
        end = buf.find(b"\n", at)
        return start, len(buf) if end < 0 else end + 1

    def _drop_line(self, buf: bytearray, sample: Sample) -> None:
        start, end = self._line_span(buf)
        del buf[start:end]

    def _duplicate_line(self, buf: bytearray, sample: Sample) -> None:
        start, end = self._line_span(buf)
        buf[start:start] = buf[start:end] * self.rng.choice((1, 2, 100))
