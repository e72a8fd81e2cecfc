"""argparse types that bound a number (no torch): a bad value is a usage error (exit 2), raised
while the arguments parse, before any slow work such as loading a model."""
import argparse
import math


def _bounded(kind, lo=None, hi=None, lo_open=False):
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") \
                from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        low_bad = lo is not None and (value <= lo if lo_open else value < lo)
        if low_bad or (hi is not None and value > hi):
            if hi is None:
                want = f"> {lo:g}" if lo_open else f">= {lo:g}"
            else:
                want = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
            raise argparse.ArgumentTypeError(f"{text} is out of range: give a value {want}")
        return value
    parse.__name__ = kind.__name__   # argparse names the type in its messages
    return parse


def int_in(lo=None, hi=None):
    return _bounded(int, lo, hi)


def float_in(lo=None, hi=None):
    return _bounded(float, lo, hi)


def positive_float():
    return _bounded(float, 0.0, None, lo_open=True)
