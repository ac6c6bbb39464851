"""The reproduce report: HTML, JSON and every linked figure; finite numbers; bad input."""

from __future__ import annotations

import json
import math
import re

import pytest

from analysis.report import Claim, finite_json, verdict_close

from .conftest import assert_one_line_error, run_cli


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    proc = run_cli("reproduce", "--quick", "--out", out, "--quiet", prog="analysis.cli", timeout=600)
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
    assert len(links) >= 10
    for name in links:
        png = out / name
        assert png.is_file() and png.stat().st_size > 2000, name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" or png.read_bytes()[:6] == b"GIF89a"
    assert len(re.findall(r"data:image/(?:png|gif);base64,", html)) == len(links)  # self-contained
    assert "index.html" in proc.stdout


def test_summary_numbers_are_finite_and_complete(report):
    out, _ = report
    summary = json.loads((out / "summary.json").read_text())
    nums = list(_numbers(summary))
    assert len(nums) > 100
    assert all(math.isfinite(v) for v in nums)
    assert set(summary["sections"]) == {"advancement", "forms", "slopes", "starfish", "weighting", "alpha", "two_mode"}
    verdicts = {c["verdict"] for c in summary["claims"]}
    assert verdicts <= {"reproduced", "partly", "differs", "not reproduced"}
    assert len(summary["claims"]) >= 15
    for c in summary["claims"]:
        assert c["ours"] and c["rule"] and c["paper"]
    # every figure a section lists was written
    for sec in summary["sections"].values():
        for name in sec["figures"]:
            assert (out / name).is_file()


def test_verdict_rule():
    assert verdict_close(4.4, 4.3, 0.25) == "reproduced"
    assert verdict_close(6.0, 4.3, 0.25) == "partly"
    assert verdict_close(11.3, 4.3, 0.25) == "differs"
    assert verdict_close(float("nan"), 4.3, 0.25) == "not reproduced"
    assert Claim("s", "c", "p", "o", "reproduced", "r").to_dict()["verdict"] == "reproduced"


def test_finite_json_rejects_nan():
    with pytest.raises(ValueError):
        finite_json({"a": [1.0, float("nan")]})


def test_reproduce_bad_input(tmp_path):
    assert_one_line_error(run_cli("reproduce", "--db-dir", tmp_path / "none", "--out", tmp_path / "r",
                                  prog="analysis.cli"))
    (tmp_path / "f").write_text("x")
    assert_one_line_error(run_cli("reproduce", "--out", tmp_path / "f", prog="analysis.cli"))
    assert_one_line_error(run_cli("reproduce", "--seed", "-1", prog="analysis.cli"))
