"""argparse types for numbers with a range: `--seed -5` is refused by the parser, naming the flag and the range,
instead of failing later inside numpy or OpenCV (or being taken silently, as `--mosaic 2` was).

    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0)
    p.add_argument("--mosaic", type=float_in(0.0, 1.0), default=1.0)
"""

from __future__ import annotations

import argparse
import math
from typing import Callable

SEED_MAX = 2**32 - 1  # numpy's seeds


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An integer in lo..hi (no upper bound when hi is None)."""
    want = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"expected {want}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in "invalid <name> value" messages
    return parse


def float_in(lo: float, hi: float) -> Callable[[str], float]:
    """A finite number in lo..hi."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number in {lo:g}..{hi:g}, got {text!r}") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise argparse.ArgumentTypeError(f"expected a number in {lo:g}..{hi:g}, got {text}")
        return value

    parse.__name__ = "number"
    return parse
