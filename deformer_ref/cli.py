"""The `deformer-ref` command (also `python -m deformer_ref`)."""
from __future__ import annotations

import argparse
import importlib
import re
import sys

from . import __version__

_ID = re.compile(r"^\s*([A-Z0-9]+-\d+(?:\s*\.\.\s*[A-Z0-9]+-\d+|\.\.\d+|/\d+)*)")


def spec_ids(obj) -> str:
    """The spec ID(s) a public function's docstring starts with ('' if none)."""
    m = _ID.match(obj.__doc__ or "")
    return m.group(1) if m else ""


def _cmd_list(args) -> int:
    import deformer_ref
    for name in deformer_ref.COMPONENTS:
        mod = importlib.import_module(f"deformer_ref.{name}")
        print(f"{name}  (spec/{ {'params': 'model'}.get(name, name)}.md)")
        for fn in getattr(mod, "__all__", []):
            if not callable(getattr(mod, fn)):
                continue
            print(f"  {name + '.' + fn:<44} {spec_ids(getattr(mod, fn))}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="deformer-ref", description=__doc__)
    p.add_argument("--version", action="version", version=f"deformer-ref {__version__}")
    sub = p.add_subparsers(dest="command")
    sub.add_parser("list", help="print the public components and their spec IDs").set_defaults(func=_cmd_list)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
