"""One golden case file per component. The registry imports exactly the modules in FILES:
one per component of deformer_ref (params has no numeric cases of its own)."""

from ... import COMPONENTS

FILES = tuple(c for c in COMPONENTS if c != "params")
