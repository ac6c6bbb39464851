"""The reproduce report: HTML, JSON and every linked figure; claims with their controls; bad input."""

from __future__ import annotations

import json
import math
import re
import time

import pytest
from qlab.analysis.report import SECTIONS
from qlab.analysis.report import sections as _sections  # noqa: F401
from qlab.analysis.report.claims import NULL_MAX, VERDICTS
from qlab.analysis.report.html import finite_json

from tests.conftest import assert_one_line_error, run_cli


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    cache = tmp_path_factory.mktemp("cache")
    proc = run_cli(
        "reproduce",
        "--quick",
        "--out",
        out,
        "--quiet",
        prog="qlab.analysis.cli",
        timeout=900,
        env={"QLAB_CACHE": str(cache)},
    )
    assert proc.returncode == 0, proc.stderr
    return out, proc


def _numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield obj


def test_report_files_and_links(report):
    out, proc = report
    html = (out / "index.html").read_text()
    links = re.findall(r'href="([^"]+\.(?:png|gif))"', html)
    assert len(links) >= 6
    for name in links:
        data = (out / name).read_bytes()
        assert len(data) > 2000, name
        assert data[:8] == b"\x89PNG\r\n\x1a\n" or data[:6] == b"GIF89a"
    assert len(re.findall(r"data:image/(?:png|gif);base64,", html)) == len(links)  # self-contained
    assert "index.html" in proc.stdout
    assert "References" in html and "Park" in html and "Hara" in html
    assert "sha256" in html


def test_summary_claims_carry_their_controls(report):
    out, _ = report
    summary = json.loads((out / "summary.json").read_text())
    assert all(math.isfinite(v) for v in _numbers(summary))
    assert set(summary["verdict_words"]) == set(VERDICTS)
    assert len(summary["claims"]) >= 20
    assert {c["key"].split(".")[0] for c in summary["claims"]} >= {
        "caterpillar",
        "slopes",
        "starfish",
        "weighting",
        "gridworld",
        "biped",
        "lamp",
    }
    for c in summary["claims"]:
        for k in ("rule", "ours", "paper", "null_pass_rate", "confidence", "verdict", "source"):
            assert k in c, (c["key"], k)
        assert c["verdict"] in VERDICTS
        assert c["rule"] and c["ours"] and c["paper"]
        if c["verdict"] == "reproduced":
            assert c["null_pass_rate"] is None or c["null_pass_rate"] <= NULL_MAX, c
            assert c["null_draws"] >= 200 or c["null_pass_rate"] is None
    for sec in summary["sections"].values():
        for name in sec["figures"]:
            assert (out / name).is_file()


def test_no_internal_names_in_the_report(report):
    out, _ = report
    text = (out / "index.html").read_text() + (out / "summary.json").read_text()
    for bad in ("seed 00", "SPEC.md", "issue ", "qlab.offline", "qlab.sim", "qlab.analysis.report"):
        assert bad not in text, bad


def test_sections_are_registered():
    assert {"calibration", "caterpillar", "slopes", "starfish", "gridworld", "biped", "lamp"} <= set(SECTIONS)


def test_finite_json_rejects_nan():
    with pytest.raises(ValueError):
        finite_json({"a": [1.0, float("nan")]})


def test_reproduce_bad_input(tmp_path):
    assert_one_line_error(
        run_cli("reproduce", "--db-dir", tmp_path / "none", "--out", tmp_path / "r", prog="qlab.analysis.cli")
    )
    (tmp_path / "f").write_text("x")
    assert_one_line_error(run_cli("reproduce", "--out", tmp_path / "f", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("reproduce", "--seed", "-1", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("reproduce", "--only", "nosuch", "--out", tmp_path / "r", prog="qlab.analysis.cli"))
    assert_one_line_error(run_cli("reproduce", "--format", "bmp", prog="qlab.analysis.cli"))


def _module_rules():
    """Every Rule a section module defines at module level (its RULES, or RULE), by key."""
    import importlib
    import pkgutil

    from qlab.analysis.report import sections
    from qlab.analysis.report.claims import Rule

    out = {}
    for info in pkgutil.iter_modules(sections.__path__):
        mod = importlib.import_module(f"{sections.__name__}.{info.name}")
        rules = getattr(mod, "RULES", None)
        values = list(rules.values() if isinstance(rules, dict) else (rules or [])) + [getattr(mod, "RULE", None)]
        out.update({r.key: r for r in values if isinstance(r, Rule)})
    return out


def test_every_registered_rule_is_judged_in_summary_json_with_its_section(report):
    """A registered rule cannot drop out of the report: its key is in summary.json, judged, with its
    section and whether it is graded; and every rule a section module defines is registered."""
    from qlab.analysis.report.claims import RULES

    out, _ = report
    summary = json.loads((out / "summary.json").read_text())
    judged = {c["key"]: c for c in summary["claims"]}
    assert len(RULES) >= 20
    missing = sorted(set(RULES) - set(judged))
    assert missing == [], missing
    for key in RULES:
        assert judged[key]["verdict"] in VERDICTS
        assert judged[key]["section"] == RULES[key].section and judged[key]["graded"] == RULES[key].graded
    assert set(_module_rules()) <= set(RULES)  # a rule defined but not registered would escape the check


def test_a_rule_removed_from_the_views_fails_the_section(monkeypatch):
    from qlab.analysis.report.sections import caterpillar

    caterpillar.check_views()  # today: every rule has its view
    views = dict(caterpillar.VIEWS)
    views.pop("mm_per_step")
    monkeypatch.setattr(caterpillar, "VIEWS", views)
    with pytest.raises(ValueError, match="mm_per_step"):
        caterpillar.build(object())  # refused before it touches the context


def test_the_report_reads_each_database_once(monkeypatch, tmp_path):
    """One full read per database (a read verifies the file; no second pass to verify it)."""
    from qlab.analysis.report import Context
    from qlab.formats import reward_db

    opened = []
    real_read, real_verify = reward_db.read, reward_db.verify

    def read(path, **kw):
        opened.append(("read", str(path)))
        return real_read(path, **kw)

    def verify(path, **kw):
        opened.append(("verify", str(path)))
        return real_verify(path, **kw)

    monkeypatch.setattr(reward_db, "read", read)
    monkeypatch.setattr(reward_db, "verify", verify)
    ctx = Context(out=tmp_path)
    dbs = ctx.dbs
    assert ctx.dbs is dbs  # loaded once per report
    assert len(opened) == len(ctx.paths) and all(kind == "read" for kind, _ in opened)
    assert len({p for _, p in opened}) == len(ctx.paths)


def test_the_report_in_a_real_browser_at_1280_px(report, tmp_path):
    """Headless Chromium (the system's) over the quick report: no console errors, every image and
    GIF loads, no horizontal overflow, the claims table and the verdict definitions are there."""
    from tests.browser import browser_page, find_chromium, served

    chromium = find_chromium()
    if chromium is None:
        pytest.skip("no Chromium on this machine (install Debian's chromium package to run the browser test)")
    out, _ = report
    with served(out) as url, browser_page(chromium) as page:
        page.goto(f"{url}/index.html")
        time.sleep(1.0)  # GIFs decode after the load event
        images = page.evaluate(
            "Array.from(document.images).map(i => [i.getAttribute('src'), i.complete && i.naturalWidth > 0])"
        )
        overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        has_claims = page.evaluate("!!document.querySelector('table.claims tbody tr')")
        has_words = page.evaluate("document.querySelectorAll('dl.verdicts dt').length")
        found = page.evaluate("document.querySelector('p.found') && document.querySelector('p.found').innerText")
        page.screenshot(tmp_path / "report-1280.png")
    assert page.errors == [] and page.failed == [], (page.errors, page.failed)
    assert images and all(ok for _, ok in images), [src for src, ok in images if not ok]
    assert overflow <= 0, f"the page is {overflow} px wider than the window"
    assert has_claims and has_words >= 6 and found.startswith("Of ")
