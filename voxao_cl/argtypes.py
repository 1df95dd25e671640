"""argparse ``type=`` converters shared by the ``voxao`` subcommands: each raises
``argparse.ArgumentTypeError`` with a message saying what was expected."""
from __future__ import annotations

import argparse
import re

import numpy as np


def size(text):
    """'512x512' -> (512, 512) (width, height)."""
    m = re.match(r'^(\d+)[xX](\d+)$', text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f'expected WIDTHxHEIGHT such as 512x512, got {text!r}')
    return int(m.group(1)), int(m.group(2))


def positive_int(text):
    """A whole number > 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a whole number, got {text!r}') from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f'must be positive, got {value}')
    return value


def positive_float(text):
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'must be a positive number, got {text}')
    return value
