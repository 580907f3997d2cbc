"""The `check` and `invariants` commands of the CLI (deformer_ref.cli parses, this runs them):
terminal text printable (spec/golden-format.md GOLD-26), --report checked before the run and
written atomically (GOLD-32), --traceback (GOLD-34), a hint for never generated large cases.
"""

from __future__ import annotations

import sys

from ..cli import _done, _print_failures, _print_skips, _progress, _say
from .cases import registry
from .report import file as reportfile
from .runner import backends, commands


def _refused(args, extensions) -> bool:
    """Check --report before the run (GOLD-32); True (after one line on stderr) if it is refused."""
    why = reportfile.refused(args.report, extensions)
    if why:
        print(why, file=sys.stderr)
    return bool(why)


def run_invariants(args) -> int:
    """`deformer-ref invariants BACKEND ...` (the parsed arguments) -> exit code."""
    if _refused(args, (".md", ".json")):
        return 2
    try:
        backends.load_backend(args.backend)
    except backends.BackendLoadError as exc:
        _say(exc, file=sys.stderr)
        return 2
    try:
        from . import invariants
    except ImportError as exc:  # hypothesis is the `test` extra
        print(f"the invariant suite needs hypothesis (pip install deformer-ref[test]): {exc}", file=sys.stderr)
        return 2
    if args.timeout is not None and not args.timeout > 0:
        print(f"--timeout: expected a positive number of seconds, got {args.timeout}", file=sys.stderr)
        return 2
    prog = _progress(args.quiet)
    rep = invariants.run(
        args.backend,
        only=args.only,
        profile=args.profile,
        hypothesis_profile=args.hypothesis_profile,
        progress=prog,
        timeout=args.timeout,
    )
    _done(prog)
    for r in rep.results:
        if r.status in ("fail", "error"):
            _say(f"FAIL {r.id} {r.name}: {r.message}".rstrip())
            if r.example:
                _say("     " + r.example.replace("\n", "\n     "))
            _say(f"     repro: {invariants.repro_line(args.backend, args.profile, r.id)}")
    if args.report:
        reportfile.write(args.report, rep.to_json() if args.report.endswith(".json") else rep.to_markdown())
    _say(f"deformer-ref invariants {args.backend} ({args.profile}, {args.hypothesis_profile}): {rep.summary()}")
    if not rep.results:
        _say(f"no invariant matches {args.only!r}", file=sys.stderr)
        return 2
    return 0 if rep.ok else 1


def no_case_hint(args) -> str:
    """Why nothing ran: no case matches, or only paper-scale cases that were never generated."""
    large = [c.id for c in registry.select(args.only, include_large=True) if c.large]
    if not large:
        return f"no case matches {args.only!r} (deformer-ref golden cases lists them)"
    gdir = f" --golden-dir {args.golden_dir}" if args.golden_dir else ""
    return (
        f"{', '.join(large)}: paper-scale, not in the store; make it with "
        f"deformer-ref golden regenerate --include-large --only {','.join(large)}{gdir}"
    )


def run_check(args) -> int:
    """`deformer-ref check BACKEND ...` (the parsed arguments) -> exit code."""
    if _refused(args, (".md", ".json", ".html")):
        return 2
    try:
        be = backends.load_backend(args.backend)
    except backends.BackendLoadError as exc:
        _say(exc, file=sys.stderr)
        return 2
    prog = _progress(args.quiet)  # repro lines carry the spec as typed and --golden-dir
    with backends.record_tracebacks() as tracebacks:
        rep = commands.check(
            be,
            profile=args.profile,
            only=args.only,
            golden_dir=args.golden_dir,
            progress=prog,
            timeout=args.timeout,
            allow_errata=args.allow_errata,
            name=args.backend,
        )
    _done(prog)
    _print_failures(rep)
    _print_skips(rep)
    if args.traceback and tracebacks:
        _say(f"traceback of the first error the backend raised:\n{tracebacks[0].rstrip()}")
    if args.report:
        ext = args.report.rsplit(".", 1)[-1]
        reportfile.write(args.report, {"json": rep.to_json, "html": rep.to_html}.get(ext, rep.to_markdown)())
    for n in rep.notes:
        _say(f"note: {n}")
    _say(f"deformer-ref check {args.backend} ({args.profile}): {rep.summary()}")
    if not rep.results:
        _say(no_case_hint(args), file=sys.stderr)
        return 2
    return 0 if rep.ok else 1
