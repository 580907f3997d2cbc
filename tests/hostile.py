"""Hostile stand-ins for keys, values and mappings (spec/inputs.md INPUT-13, INPUT-15), shared by
the params, loader-fuzz and torch load_state_dict tests."""

import numpy as np


class BadStr:
    """A key whose __str__ and __repr__ raise."""

    def __str__(self):
        raise RuntimeError("no __str__")

    __repr__ = __str__

    def __hash__(self):
        return 7


class QuietStr(str):
    """A str key whose __str__ raises: its text is still its own."""

    def __str__(self):
        raise RuntimeError("no __str__")


class Unprintable(Exception):
    def __str__(self):
        raise RuntimeError("no __str__")


class Raises:
    """An array-like whose __array__ raises `exc` (declaring `shape` if given)."""

    def __init__(self, exc, shape=None):
        self.exc = exc
        if shape is not None:
            self.shape = shape

    def __array__(self, dtype=None, copy=None):
        raise self.exc


class Declared:
    """An array-like that declares `shape`, converts to `value` (zeros of `shape` by default; it may
    disagree with the shape) and records whether anything converted it."""

    def __init__(self, shape, value=None):
        self.shape, self.value, self.dtype, self.converted = shape, value, np.dtype(np.float64), False

    def __array__(self, dtype=None, copy=None):
        self.converted = True
        return np.zeros(self.shape) if self.value is None else np.asarray(self.value)


class BadShape:
    @property
    def shape(self):
        raise SystemExit("shape")


class BadItems(dict):
    def items(self):
        raise SystemExit("items")


def zero_stride(n, dtype=np.float32):
    """n elements viewing one: converting it to float64 would need 8 n bytes."""
    return np.lib.stride_tricks.as_strided(np.zeros(1, dtype), shape=(n,), strides=(0,))
