"""``qlab compile``: build the off-line learning kernels ahead of time, once per install."""

from __future__ import annotations

import argparse
import json

from qlab.cli import args as A
from qlab.errors import QlabError

EXAMPLE = """\
example:
  qlab compile
  qlab compile --check

The learner loop, the motion-form walks and the exact optimum's recursion are compiled by numba
the first time they run and cached on disk; every new process still pays about 0.5 s of CPU to
start numba. After 'qlab compile' (7-20 s) the same kernels run from one prebuilt module and
'qlab learn' starts without numba. The first 'qlab learn' without a current build runs this
itself, once. The build is tied to the kernels' source: after an update
of qlab the kernels fall back to numba until 'qlab compile' is run again. Both paths give the
same numbers bit for bit.
"""


def register(subparsers) -> None:
    """Add the ``compile`` verb."""
    p = subparsers.add_parser(
        "compile",
        help="build the learning kernels ahead of time so that qlab learn starts fast",
        description="Compile the off-line learning kernels ahead of time (no numba needed at run time).",
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--check", action="store_true", help="only report whether a current build exists")
    A.add_json(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Build (or check) the ahead-of-time kernels."""
    import time

    from qlab.offline import compiled

    built = False
    seconds = 0.0
    if not args.check:
        t0 = time.perf_counter()
        try:
            compiled.build()
        except QlabError:
            raise
        except Exception as exc:  # a missing C toolchain or linker: the numba path still works
            msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            raise QlabError(f"compiling the kernels failed ({msg}); qlab learn keeps using numba") from None
        seconds = time.perf_counter() - t0
        built = True
    current = compiled.aot_path().is_file()
    if args.json:
        print(json.dumps({"built": built, "current": current, "seconds": seconds, "module": compiled.aot_path().name}))
    elif built:
        print(f"built the learning kernels in {seconds:.0f} s; qlab learn now runs them without numba")
    else:
        print("a current build exists" if current else "no current build: kernels run with numba (run qlab compile)")
    return 0 if current else 1
