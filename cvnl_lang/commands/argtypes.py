"""Argument types shared by the commands: argparse turns their ArgumentTypeError into a usage error."""
from __future__ import annotations

import argparse


def int_in(lo: int, hi: int | None = None):
    """An integer argument at least ``lo`` (and at most ``hi``)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if hi is None and n < lo:
            raise argparse.ArgumentTypeError(f"must be at least {lo}: {n}")
        if hi is not None and not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"must be between {lo} and {hi}: {n}")
        return n
    return parse
