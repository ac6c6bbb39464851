"""The reproduce report: every experiment of the papers, each claim judged by a rule that could fail.

``qlab-analyze reproduce [--out report/] [--quick]`` runs every registered section (see
:mod:`qlab.analysis.report.sections`), writes the figures, ``summary.json`` (every number in the page,
and per claim: rule, our value, the paper's, null pass rate, bootstrap confidence, verdict) and a
self-contained ``index.html``.

A section is a function ``build(ctx) -> Section | list[Section]`` registered with
``@SECTIONS.add(key, order=...)``; it judges its claims with :func:`qlab.analysis.report.claims.judge`.
Each rule registers itself with its section and two cases, evidence it must hold on and evidence
it must not (``RULES.add(rule, section=key, holds=..., fails=...)``); a section that does not
judge one of its registered rules stops the report. The report, the claims engine and the HTML
know nothing about any particular section.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from qlab.analysis.report.claims import RULES, ClaimResult
from qlab.errors import QlabError
from qlab.formats.catalog import report_roles

__all__ = ["Section", "Context", "SECTIONS", "reproduce", "DATABASES"]

# The databases the report reads, by role: name of the shipped file (the shipped databases' catalogue).
DATABASES = report_roles()


@dataclass
class Section:
    """A section of the report: text, tables, figures, judged claims and its data."""

    key: str
    title: str
    text: str = ""
    data: dict = field(default_factory=dict)
    figures: list[tuple[str, str]] = field(default_factory=list)  # (file name, caption)
    tables: list[tuple[str, list[str], list[list[str]]]] = field(default_factory=list)  # caption, header, rows
    claims: list[ClaimResult] = field(default_factory=list)
    seconds: float = 0.0


class Registry:
    """Report sections by key, in page order (like dm_control's SUITE)."""

    def __init__(self):
        self._items: dict[str, tuple[int, Callable]] = {}

    def add(self, key: str, *, order: int):
        """Decorator registering ``build(ctx)`` under ``key``."""

        def deco(fn):
            if key in self._items:
                raise ValueError(f"report section {key!r} registered twice")
            self._items[key] = (order, fn)
            return fn

        return deco

    def __iter__(self):
        return iter(k for k, _ in sorted(self._items.items(), key=lambda kv: kv[1][0]))

    def __getitem__(self, key: str) -> Callable:
        return self._items[key][1]

    def __len__(self) -> int:
        return len(self._items)


SECTIONS = Registry()


@dataclass
class Context:
    """What every section gets: where to write, how thorough, the databases loaded once.

    Attributes:
        out: output folder.
        quick: fewer runs (for a first look and the tests); null controls and bootstrap keep
            their draw counts.
        seed: root seed of every random draw in the report.
        db_dir: folder of the databases.
        formats: figure formats ("png" always first; "svg", "pdf" on request).
        draws: null and bootstrap draws per claim.
        cache_dir: where judged claims that depend only on the databases are cached (None: off).
    """

    out: Path
    quick: bool = False
    seed: int = 0
    db_dir: Path | None = None
    formats: tuple[str, ...] = ("png",)
    draws: int = 200
    cache_dir: Path | None = None
    progress: Callable[[str], None] = field(default=lambda msg: None)

    @cached_property
    def paths(self) -> dict[str, Path]:
        """Path of each database the report reads."""
        from qlab.formats.catalog import find_database

        if self.db_dir is None:
            return {role: find_database(name) for role, name in DATABASES.items()}
        folder = Path(self.db_dir)
        if not folder.is_dir():
            raise QlabError(f"--db-dir {folder} is not a folder")
        paths = {role: folder / f"{name}.h5" for role, name in DATABASES.items()}
        missing = [p.name for p in paths.values() if not p.is_file()]
        if missing:
            raise QlabError(
                f"missing databases in {folder}: {', '.join(missing)}; build them with `qlab build --preset paper "
                f"--out {folder}` or leave out --db-dir to use the shipped ones"
            )
        return paths

    @cached_property
    def dbs(self) -> dict:
        """Every database, read once (a read verifies everything :func:`verify` checks)."""
        from qlab.formats.reward_db import read

        out = {}
        for role, p in self.paths.items():
            try:
                out[role] = read(p)
            except QlabError as exc:
                raise QlabError(f"{exc}; rebuild it with qlab build --preset paper") from None
        return out

    @cached_property
    def tables(self) -> dict:
        """:class:`qlab.analysis.report.evidence.Tables` of every database."""
        from qlab.analysis.report.evidence import tables_of

        return {role: tables_of(db) for role, db in self.dbs.items()}

    @cached_property
    def sha256(self) -> dict[str, str]:
        """sha256 of every database file (provenance, and the claims cache key)."""
        return {role: hashlib.sha256(p.read_bytes()).hexdigest() for role, p in self.paths.items()}

    def figure(self, name: str, fig) -> str:
        """Save ``fig`` as ``name`` (PNG) and in every extra format; return the PNG's name."""
        from qlab.analysis.style import save_figure

        stem = Path(name).stem
        for ext in self.formats[1:]:
            fig.savefig(self.out / f"{stem}.{ext}")
        save_figure(fig, self.out / f"{stem}.png")
        return f"{stem}.png"

    def judge_all(self, rules, evidence, *, depends: list[str], null=None, bootstrap=None) -> list[ClaimResult]:
        """Judge every rule on ``evidence``, sharing one set of draws (computed only on a cache miss).

        Args:
            rules: the rules.
            evidence: our evidence (the form every rule's test takes).
            depends: the databases (roles) the draws depend on, for the cache key.
            null: ``make(draws) -> list`` of null evidence, or None.
            bootstrap: ``make(draws) -> list`` of bootstrap evidence, or None.
        """
        from qlab.analysis.report.claims import judge

        draws: dict = {}

        def get(kind, make):
            if make is None:
                return None
            if kind not in draws:
                draws[kind] = make(self.draws)
            return draws[kind]

        return [
            self.cached(
                r,
                depends,
                lambda r=r: judge(r, evidence, null=get("null", null), bootstrap=get("boot", bootstrap)),
            )
            for r in rules
        ]

    def gif(self, name: str, role: str, form, *, transitions: int = 12) -> str:
        """Replay ``form`` on database ``role`` in PyBullet, in real time, and write it as a GIF; return its name."""
        from qlab.sim.replay import RenderConfig, replay, write_gif

        cfg = RenderConfig(width=640, height=400, fps=15.0, realtime=True)
        res = replay(self.dbs[role], tuple(form), steps=transitions, render=cfg)
        write_gif(res.frames, self.out / name, fps=15.0)
        return name

    def cached(self, rule, depends: list[str], compute: Callable[[], ClaimResult]) -> ClaimResult:
        """A judged claim from the cache if nothing it depends on has changed.

        The key (:func:`claim_cache_key`) covers the rule (its words and the source of the modules
        that define its test, its evidence and its draws), the claims engine, the databases it
        depends on (their SHA-256), the seed, the draw count and qlab's version: editing any of
        them judges the claim again.
        """
        if self.cache_dir is None:
            return compute()
        from qlab.analysis.report.claims import ClaimResult as CR

        h = claim_cache_key(rule, [self.sha256[d] for d in depends], seed=self.seed, draws=self.draws)
        path = self.cache_dir / f"{rule.key}-{h}.json"
        if path.is_file():
            try:
                d = json.loads(path.read_text())
                for derived in ("section", "graded"):  # written from the registry, not fields
                    d.pop(derived, None)
                return CR(**d)
            except (ValueError, TypeError):
                pass
        res = compute()
        try:
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_text(json.dumps(res.to_dict()))
            os.replace(tmp, path)
        except OSError:
            pass  # a cache is a convenience: a read-only home only costs time
        return res


def _source_of(obj) -> str:
    """The source of the module that defines ``obj`` (a function, possibly wrapped), or "" if none."""
    import inspect

    seen = set()
    while obj is not None and id(obj) not in seen:
        seen.add(id(obj))
        module = inspect.getmodule(obj)
        if module is not None and getattr(module, "__file__", None):
            try:
                return Path(module.__file__).read_text()
            except OSError:
                return ""
        obj = getattr(obj, "__wrapped__", None)
    return ""


def claim_cache_key(rule, data_sha256: list[str], *, seed: int, draws: int) -> str:
    """The cache key of a judged claim: the rule's words and code, the data's fingerprints, qlab's version.

    The code is the source of the module that defines the rule's test and of every module its
    closure reaches (a section wraps each rule's test in a view of its evidence), and of the
    claims engine; so editing a rule's text, its test, its section's null or bootstrap draws, or
    the engine changes the key.
    """
    import inspect

    from qlab import __version__
    from qlab.analysis.report import claims, evidence

    test = rule.test
    sources = {_source_of(test)}
    for cell in getattr(test, "__closure__", None) or ():
        try:
            value = cell.cell_contents
        except ValueError:
            continue
        if callable(value):
            sources.add(_source_of(value))
    sources |= {inspect.getsource(claims), inspect.getsource(evidence)}
    words = [rule.key, rule.source, rule.claim, rule.paper, rule.text, rule.null]
    blob = json.dumps([words, sorted(sources), data_sha256, int(seed), int(draws), __version__])
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _git_commit() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        r = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return r.stdout.strip() if r.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for pkg in ("qlab", "numpy", "numba", "h5py", "pybullet", "matplotlib", "gymnasium"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def default_cache_dir() -> Path:
    """``$QLAB_CACHE`` or ``$XDG_CACHE_HOME/qlab`` (``~/.cache/qlab``)."""
    if os.environ.get("QLAB_CACHE"):
        return Path(os.environ["QLAB_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "qlab"


def reproduce(
    out: Path,
    *,
    db_dir: Path | None = None,
    quick: bool = False,
    seed: int = 0,
    progress: bool = True,
    formats: tuple[str, ...] = ("png",),
    only: list[str] | None = None,
    cache: bool = True,
    command: str = "",
    draws: int = 200,
) -> dict:
    """Run every registered section and write the report into ``out``; return summary.json's content."""
    from qlab.analysis.report import html as report_html
    from qlab.analysis.report import sections as _sections  # noqa: F401  (registers every section)

    t0 = time.perf_counter()

    def say(msg):
        if progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise QlabError(f"--out {out} exists and is not a folder")
    unknown = [k for k in (only or []) if k not in list(SECTIONS)]
    if unknown:
        raise QlabError(f"unknown report section(s) {', '.join(unknown)}; sections: {', '.join(SECTIONS)}")
    ctx = Context(
        out=out,
        quick=quick,
        seed=seed,
        db_dir=db_dir,
        formats=formats,
        cache_dir=(default_cache_dir() / "claims") if cache else None,
        progress=say,
        draws=draws,
    )
    ctx.dbs  # noqa: B018  (fail early, before any output, if a database is missing or unsound)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QlabError(f"cannot create --out {out}: {exc.strerror}") from None
    sections: list[Section] = []
    for key in SECTIONS:
        if only and key not in only:
            continue
        say(key)
        t = time.perf_counter()
        res = SECTIONS[key](ctx)
        built = res if isinstance(res, list) else [res]
        missing = RULES.missing(key, [c.key for s in built for c in s.claims])
        if missing:  # a registered rule cannot drop out of the report
            raise QlabError(f"report section {key!r} did not judge its rule(s) {', '.join(missing)}")
        for i, s in enumerate(built):
            s.seconds = time.perf_counter() - t if i == len(built) - 1 else 0.0
            sections.append(s)
    meta = {
        "quick": quick,
        "seed": seed,
        "seconds": time.perf_counter() - t0,
        "git_commit": _git_commit(),
        "versions": _versions(),
        "databases": {
            DATABASES[r]: {
                "file": p.name,
                "sha256": ctx.sha256[r],
                "numerics": ctx.dbs[r].attrs.get("numerics_check"),
                "history": ctx.dbs[r].attrs.get("history_check"),
            }
            for r, p in ctx.paths.items()
        },
        "command": command or "qlab-analyze reproduce",
        "null_draws": ctx.draws,
    }
    summary = report_html.write_report(sections, out, meta)
    say(f"wrote {out / 'index.html'} and summary.json")
    return summary
