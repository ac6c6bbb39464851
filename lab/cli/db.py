"""``qlab show`` and ``qlab verify``: look at a reward database and check that it is sound."""

from __future__ import annotations

import argparse
import json

from qlab.cli import args as A
from qlab.errors import QlabError
from qlab.formats import reward_db

SHOW_EXAMPLE = """\
example:
  qlab show caterpillar-flat
  qlab show starfish-flat --json
"""

VERIFY_EXAMPLE = """\
example:
  qlab verify caterpillar-flat
  qlab verify starfish-flat --json

exit status: 0 if the database is sound, 1 otherwise.
"""


def register(subparsers) -> None:
    """Add the ``show`` and ``verify`` verbs."""
    show = subparsers.add_parser(
        "show",
        help="summarise a reward database",
        description=(
            "Print a reward database's robot, terrain, completeness, ranges of the mean\n"
            "travel and of the rewards, the largest spread over repeats, failures and\n"
            "provenance (seed, URDF digest, versions, build config)."
        ),
        epilog=SHOW_EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    show.add_argument("db", metavar="DB", type=A.database, help="reward database by name or path")
    A.add_json(show, "the summary")
    show.set_defaults(func=run_show)

    verify = subparsers.add_parser(
        "verify",
        help="check a reward database's integrity",
        description=(
            "Read every dataset (fletcher32 checksums), check the format version, the\n"
            "attributes fingerprint and the schema, and recompute counts, means, standard\n"
            "deviations and rewards from the samples. Every qlab command runs the same checks\n"
            "when it opens a database; this verb lists every problem instead of the first.\n"
            "The report goes to stdout; a failed verification ends with one line on stderr."
        ),
        epilog=VERIFY_EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    verify.add_argument("db", metavar="DB", type=A.database, help="reward database by name or path")
    A.add_json(verify, "the report")
    verify.set_defaults(func=run_verify)


def _fmt(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def format_summary(s: dict) -> list[str]:
    """Human-readable lines for a :func:`qlab.formats.reward_db.summary` dict."""
    rows: list[tuple[str, str]] = []
    c = s["completeness"]
    rows.append(("database", str(s["path"])))
    rows.append(("robot", f"{s['robot']} on {s['terrain']}"))
    rows.append(("size", f"{s['n_states']} postures x {s['n_joints']} joints, {s['n_repeats']} repeats"))
    rows.append(
        (
            "complete",
            f"{'yes' if c['complete'] else 'no'} ({c['measured']}/{c['transitions']} transitions"
            f" measured, {100 * c['fraction']:.1f}%; count {c['min_count']}..{c['max_count']})",
        )
    )
    for k, r in s["mean"].items():
        rows.append((f"mean {k}", f"{_fmt(r['min'])} .. {_fmt(r['max'])} {r['unit']}"))
    for name, r in s["reward"].items():
        rows.append(
            (
                f"reward {name}",
                f"{_fmt(r['min'])} .. {_fmt(r['max'])} (1.0 = {r['scale']:.4g} {r['unit']}, from {r['source']})",
            )
        )
    for k, r in s["largest_std"].items():
        where = "" if r["from"] is None else f" at {r['from']} -> {r['to']}"
        rows.append((f"max std {k}", f"{_fmt(r['value'])} {r['unit']}{where}"))
    f = s["failures"]
    rows.append(("failures", f"{f['samples']} sample(s) in {f['transitions']} transition(s)"))
    p = s["provenance"]
    rows.append(("seed", str(p["seed"])))
    rows.append(("urdf sha256", str(p["urdf_sha256"])))
    rows.append(("created", f"{p['created_utc']} (format version {p['format_version']})"))
    rows.append(("versions", ", ".join(f"{k} {v}" for k, v in p["versions"].items())))
    rows.append(("config", ", ".join(f"{k}={v}" for k, v in p["config"].items()) or "{}"))
    num = s.get("numerics")
    if num:
        from qlab.formats.numerics import NumericsCheck

        first, *more = NumericsCheck.from_dict(num).lines()
        rows.append(("numerics", first.removeprefix("numerics: ")))
        rows += [("", line.strip()) for line in more]
    else:
        rows.append(("numerics", "not checked (qlab build with --check-numerics measures it and stores it)"))
    hist = s.get("history")
    if hist:
        from qlab.formats.history import HistoryCheck

        first, *more = HistoryCheck.from_dict(hist).summary_lines()
        rows.append(("history", first))
        rows += [("", line) for line in more]
    elif not s.get("certificate"):
        rows.append(("history", "not checked (qlab build stores it; rerun it on this database to add it)"))
    so = s.get("second_order")
    if so:
        from qlab.formats.second_order import SecondOrder

        rows.append(("", "history-aware: " + SecondOrder.from_dict(so).summary_line()))
    cert = s.get("certificate")
    if cert:  # written by an adaptive build
        cyc = "-".join(map(str, cert.get("cycle") or [])) or "none"
        rows.append(
            (
                "certificate",
                f"{'certified' if cert.get('certified') else 'NOT certified'}: cycle {cyc},"
                f" mean {_fmt(cert.get('mean'))},"
                f" bounds {_fmt(cert.get('lower'))} .. {_fmt(cert.get('upper'))} mm/step (tolerance"
                f" {cert.get('tolerance')}, confidence {cert.get('confidence')}); {cert.get('executions')} executions"
                f" of {cert.get('measured_transitions')}/{cert.get('transitions')} transitions ({cert.get('stop')})",
            )
        )
    width = max(len(label) for label, _ in rows) + 2
    return [f"{label:<{width}}{text}" for label, text in rows]


def run_show(args: argparse.Namespace) -> int:
    """Print the summary of ``args.db``."""
    db = reward_db.read(args.db)
    s = reward_db.summary(db)
    if isinstance(db.attrs.get("certificate"), str):  # an adaptive build's certificate
        s["certificate"] = json.loads(db.attrs["certificate"])
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print("\n".join(format_summary(s)))
    return 0


def run_verify(args: argparse.Namespace) -> int:
    """Verify ``args.db``; the report goes to stdout, a one-line verdict to stderr on failure."""
    report = reward_db.verify(args.db)
    if args.json:
        print(
            json.dumps(
                {
                    "path": str(args.db),
                    "ok": report.ok,
                    "checks": report.checks,
                    "problems": report.problems,
                },
                indent=2,
            )
        )
    else:
        for check in report.checks:
            print(f"ok       {check}")
        for problem in report.problems:
            print(f"PROBLEM  {problem}")
        if report.ok:
            print(f"{args.db}: sound ({len(report.checks)} checks)")
    if report.ok:
        return 0
    first = report.problems[0] if report.problems else "unknown problem"
    more = f" (and {len(report.problems) - 1} more)" if len(report.problems) > 1 else ""
    raise QlabError(f"{args.db}: not sound: {first}{more}")
