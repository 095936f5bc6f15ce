"""tools.fuzz's shared pieces: the byte-level mutators, what a target reports (``Outcome``) and
how a bug is recorded (``_bug``, which stops the target unless it keeps going)."""
from __future__ import annotations

import random
import traceback
from dataclasses import dataclass, field

from bus import messages as m

# ------------------------------------------------------------------------------ generic mutators

_F32 = (0.0, -0.0, 1.5, -3.25, 1e30, -1e30, 3.4e38, float("inf"), float("-inf"), float("nan"), 1e-40)   # float32 values worth a try
_INTERESTING_U8 = (0, 1, 2, 7, 8, 9, 0x3F, 0x40, 0x7F, 0x80, 0xC0, 0xFE, 0xFF)


def mutate_bytes(rng: random.Random, data: bytes, max_len: int = 4096) -> bytes:
    """A few byte-level mutations of ``data`` (AFL's havoc, in small)."""
    b = bytearray(data)
    for _ in range(rng.choice((1, 1, 1, 2, 3, 5))):
        op = rng.randrange(9)
        if op == 0 and b:                                   # flip a bit
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and b:                                 # an interesting byte
            b[rng.randrange(len(b))] = rng.choice(_INTERESTING_U8)
        elif op == 2 and b:                                 # a random byte
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif op == 3 and b:                                 # truncate
            del b[rng.randrange(len(b)):]
        elif op == 4 and b:                                 # delete a run
            i = rng.randrange(len(b))
            del b[i:i + rng.randint(1, 8)]
        elif op == 5:                                       # insert random bytes
            i = rng.randint(0, len(b))
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op == 6 and b:                                 # duplicate a run
            i = rng.randrange(len(b))
            j = min(len(b), i + rng.randint(1, 16))
            b[i:i] = b[i:j]
        elif op == 7 and len(b) >= 2:                       # swap two bytes
            i, j = rng.randrange(len(b)), rng.randrange(len(b))
            b[i], b[j] = b[j], b[i]
        elif op == 8 and b:                                 # an extreme u16/u32 in place
            i = rng.randrange(len(b))
            w = rng.choice((b"\xff\xff", b"\x00\x00", b"\xff\xff\xff\xff", b"\x00\x00\x80\x7f",
                            b"\x00\x00\xc0\x7f", b"\xff\xff\x7f\x7f"))   # (+inf, nan, max f32)
            b[i:i + len(w)] = w
    return bytes(b[:max_len])


def _rand_data(rng: random.Random, n: int | None = None) -> bytes:
    n = rng.randint(0, m.MAX_DLC) if n is None else n
    return bytes(rng.randrange(256) for _ in range(n))


@dataclass
class Outcome:
    """What a target did with its inputs."""
    target: str
    inputs: int = 0
    rejected: int = 0                  # inputs (or parts of them) the product rejected, as it counts them
    counters: dict = field(default_factory=dict)
    bugs: list = field(default_factory=list)     # (exception text, input repr)
    seconds: float = 0.0


class FuzzBug(Exception):
    pass


def _bug(out: Outcome, exc: BaseException, data, keep_going: bool) -> None:
    tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
    out.bugs.append({"error": f"{type(exc).__name__}: {exc}", "input": repr(data)[:400], "where": tb[-2].strip()[:300]})
    if not keep_going:
        raise FuzzBug(out.bugs[-1])
