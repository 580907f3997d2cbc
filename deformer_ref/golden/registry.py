"""The one registry of golden cases, gathered from one case file per component (golden/cases/).

Each case: id "component/case", the public function it calls (dotted path inside deformer_ref),
a seeded input builder, and (through its component) its tolerances. regenerate / verify / check /
the pytest plugin all read CASES; nothing else lists cases, and nothing read from a store file
decides which function a case runs (GOLD-11).
"""

from __future__ import annotations

import fnmatch
import importlib
import zlib
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Case:
    id: str
    function: str  # e.g. "attention.multi_head_attention"
    build: Callable  # rng -> (args list, kwargs dict)
    large: bool = False  # generated on demand only (--include-large), never committed
    note: str = ""
    erratum: str = ""  # the spec/errata.md ID this case pins, if any ("E-8")

    @property
    def component(self):
        return self.id.split("/", 1)[0]

    @property
    def local(self):
        return self.id.split("/", 1)[1]

    @property
    def seed(self):
        return zlib.crc32(self.id.encode())


CASES: list = []


def case(id, function, note="", large=False, erratum=""):
    """Decorator for a builder `rng -> (args, kwargs)`: declares the golden case `id`."""

    def deco(fn):
        if any(c.id == id for c in CASES):
            raise ValueError(f"duplicate golden case id {id!r}")
        comp, _, local = id.partition("/")
        if not comp.isidentifier() or not local or "/" in local or not all(ch.isalnum() or ch == "_" for ch in local):
            raise ValueError(f"golden case id {id!r}: expected 'component/name' of letters, digits and _")
        CASES.append(Case(id, function, fn, large=large, note=note, erratum=erratum))
        return fn

    return deco


def oracle_function(c: Case):
    """The oracle's callable for case `c` (resolved from the registry's own declaration)."""
    obj = importlib.import_module("deformer_ref")
    for part in c.function.split("."):
        obj = getattr(obj, part)
    return obj


def get(case_id) -> Case:
    for c in CASES:
        if c.id == case_id:
            return c
    raise KeyError(case_id)


def select(only=None, include_large=False):
    """Cases matching `only` (comma-separated): a pattern that is a case id selects that case only
    (so a repro line runs one case); any other is an fnmatch pattern or a substring of the id."""
    pats = [p.strip() for p in only.split(",")] if only else None
    ids = {c.id for c in CASES}

    def hit(cid, p):
        return cid == p if p in ids else fnmatch.fnmatch(cid, p) or p in cid

    out = []
    for c in CASES:
        if c.large and not include_large:
            continue
        if pats and not any(hit(c.id, p) for p in pats):
            continue
        out.append(c)
    return out


def _gather():
    from .cases import FILES

    for name in FILES:
        importlib.import_module(f"{__package__}.cases.{name}")


_gather()
