"""The 20-bit semantic code of a functional area: which hand parts touch it, and what they do.

Text form (as the seed paper prints it): five groups of three touch bits, one per finger in the
order thumb, index, middle, ring, little, each group read distal, middle, proximal; then the palm
bit; then ``|`` and the four intention bits press, click, slide, firmly-touch::

    100,000,000,000,000,0|1000     thumb distal touches, then presses

Integer form — the one bit order used everywhere in touchgrasp: read the text as a 20-digit
binary number, most significant bit first. Touch bit ``k`` (``PARTS[k]``) is bit ``19 - k`` and
intention bit ``m`` (``INTENTIONS[m]``) is bit ``3 - m``. So ``int("100,...,0|1000") ==
0b1000_0000_0000_0000_1000 == 524296`` and a code without intention is a multiple of 16.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from touchgrasp.errors import TouchgraspError

FINGERS = ("thumb", "index", "middle", "ring", "little")
PHALANGES = ("distal", "middle", "proximal")
PARTS: tuple[str, ...] = tuple(f"{f}_{p}" for f in FINGERS for p in PHALANGES) + ("palm",)
INTENTIONS: tuple[str, ...] = ("press", "click", "slide", "firmly_touch")

NUM_TOUCH_BITS = len(PARTS)  # 16
NUM_INTENTION_BITS = len(INTENTIONS)  # 4
NUM_BITS = NUM_TOUCH_BITS + NUM_INTENTION_BITS  # 20
MAX_CODE = (1 << NUM_BITS) - 1

_PART_INDEX = {name: i for i, name in enumerate(PARTS)}
_INTENTION_INDEX = {name: i for i, name in enumerate(INTENTIONS)}
_TEXT_RE = re.compile(r"^([01]{3}),([01]{3}),([01]{3}),([01]{3}),([01]{3}),([01])\|([01]{4})$")
_CANONICAL_EXAMPLE = "100,000,000,000,000,0|1000"


class CodeError(TouchgraspError, ValueError):
    """A semantic code that is not well formed (text, integer or names)."""


def part_index(name: str) -> int:
    """Index of a hand part in PARTS (the touch-bit order); CodeError for unknown names."""
    try:
        return _PART_INDEX[name]
    except KeyError:
        raise CodeError(f"unknown hand part {name!r}; expected one of: {', '.join(PARTS)}") from None


def intention_index(name: str) -> int:
    """Index of an intention in INTENTIONS; CodeError for unknown names."""
    try:
        return _INTENTION_INDEX[name]
    except KeyError:
        raise CodeError(
            f"unknown intention {name!r}; expected one of: {', '.join(INTENTIONS)}"
        ) from None


@dataclass(frozen=True, order=True)
class SemanticCode:
    """An immutable, hashable 20-bit code. Build it with parse, from_int or from_parts."""

    value: int

    def __post_init__(self) -> None:
        if isinstance(self.value, bool) or not isinstance(self.value, (int, np.integer)):
            raise CodeError(f"a semantic code is an integer, found {type(self.value).__name__}")
        if not 0 <= int(self.value) <= MAX_CODE:
            raise CodeError(
                f"a semantic code has {NUM_BITS} bits (0..{MAX_CODE}), found {int(self.value)}"
            )
        object.__setattr__(self, "value", int(self.value))

    # construction -------------------------------------------------------------------------
    @classmethod
    def from_int(cls, n: int) -> "SemanticCode":
        return cls(n)

    @classmethod
    def parse(cls, text: str) -> "SemanticCode":
        """Parse the canonical text form, e.g. ``100,000,000,000,000,0|1000``."""
        if not isinstance(text, str):
            raise CodeError(f"code text must be a string, found {type(text).__name__}")
        m = _TEXT_RE.match(text.strip())
        if m is None:
            raise CodeError(
                f"malformed code text {text!r}: expected five comma-separated groups of three "
                f"0/1 touch bits, a palm bit, '|' and four intention bits, "
                f"e.g. {_CANONICAL_EXAMPLE!r}"
            )
        return cls(int("".join(m.groups()), 2))

    @classmethod
    def from_parts(
        cls, parts: Iterable[str] = (), intentions: Iterable[str] = ()
    ) -> "SemanticCode":
        """Build from hand-part and intention names (see PARTS and INTENTIONS)."""
        if isinstance(parts, str) or isinstance(intentions, str):
            raise CodeError("parts and intentions are lists of names, not a single string")
        value = 0
        for p in parts:
            value |= 1 << (NUM_BITS - 1 - part_index(p))
        for i in intentions:
            value |= 1 << (NUM_INTENTION_BITS - 1 - intention_index(i))
        return cls(value)

    @classmethod
    def coerce(cls, code: "SemanticCode | str | int") -> "SemanticCode":
        """Accept a SemanticCode, its text or its integer form."""
        if isinstance(code, SemanticCode):
            return code
        if isinstance(code, str):
            s = code.strip()
            if s.isdigit():
                return cls.from_int(int(s))
            return cls.parse(s)
        return cls.from_int(code)

    # views --------------------------------------------------------------------------------
    def __int__(self) -> int:
        return self.value

    def __index__(self) -> int:
        return self.value

    def __str__(self) -> str:
        b = format(self.value, f"0{NUM_BITS}b")
        groups = [b[i : i + 3] for i in range(0, 15, 3)]
        return ",".join(groups) + "," + b[15] + "|" + b[16:]

    def __repr__(self) -> str:
        parts = "+".join(self.parts) or "none"
        intents = "+".join(self.intentions) or "none"
        return f"SemanticCode('{self}'  touch={parts}  intent={intents})"

    @property
    def touch_value(self) -> int:
        """The 16 touch bits as an integer (intention bits dropped)."""
        return self.value >> NUM_INTENTION_BITS

    @property
    def intention_value(self) -> int:
        return self.value & ((1 << NUM_INTENTION_BITS) - 1)

    @property
    def touch_bits(self) -> np.ndarray:
        """16-element uint8 0/1 array in PARTS order."""
        return np.array(
            [(self.value >> (NUM_BITS - 1 - k)) & 1 for k in range(NUM_TOUCH_BITS)], dtype=np.uint8
        )

    @property
    def intention_bits(self) -> np.ndarray:
        """4-element uint8 0/1 array in INTENTIONS order."""
        return np.array(
            [(self.value >> (NUM_INTENTION_BITS - 1 - m)) & 1 for m in range(NUM_INTENTION_BITS)],
            dtype=np.uint8,
        )

    @property
    def bits(self) -> np.ndarray:
        """All 20 bits, touch bits then intention bits (the text order)."""
        return np.concatenate([self.touch_bits, self.intention_bits])

    @property
    def parts(self) -> tuple[str, ...]:
        return tuple(p for p, b in zip(PARTS, self.touch_bits) if b)

    @property
    def intentions(self) -> tuple[str, ...]:
        return tuple(i for i, b in zip(INTENTIONS, self.intention_bits) if b)

    @property
    def is_empty(self) -> bool:
        """True for code 0: a non-functional area no part must touch."""
        return self.value == 0

    def touches(self, part: str) -> bool:
        return bool((self.value >> (NUM_BITS - 1 - part_index(part))) & 1)

    def intends(self, intention: str) -> bool:
        return bool((self.value >> (NUM_INTENTION_BITS - 1 - intention_index(intention))) & 1)

    def explain(self) -> str:
        """The code in words, for people."""
        if self.is_empty:
            return f"{self}: no hand part touches this area (non-functional)"
        touch = ", ".join(p.replace("_", " ") for p in self.parts) or "no hand part"
        intent = ", ".join(i.replace("_", " ") for i in self.intentions)
        then = f"; then: {intent}" if intent else "; no intention after contact"
        return f"{self}: touched by {touch}{then}"


def touch_bits_matrix(codes: Iterable[SemanticCode | int]) -> np.ndarray:
    """[K,16] uint8 matrix of touch bits for several codes (vectorised for datasets)."""
    vals = np.asarray([int(c) for c in codes], dtype=np.int64).reshape(-1, 1)
    shifts = NUM_BITS - 1 - np.arange(NUM_TOUCH_BITS, dtype=np.int64)
    return ((vals >> shifts) & 1).astype(np.uint8)
