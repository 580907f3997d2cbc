"""Adapters that turn a port of Deformer into a backend for `deformer-ref check` (spec/porting.md).

`deformer_ref.adapters.torch` (needs the `torch` extra: `pip install deformer-ref[torch]`) holds
the PyTorch glue: dtype-explicit conversion, a dtype-safe state_dict loader, forward-hook capture,
the MANO `ready_arguments` dict of a MANOModel, and `model_backend` for the model/* cases.
This package imports nothing optional; import the submodule you need.
"""

__all__ = ["torch"]
