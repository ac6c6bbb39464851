"""The one parser of user counts (qlab.checks)."""

from __future__ import annotations

import pytest
from qlab.checks import parse_count
from qlab.errors import QlabError


def test_parse_count():
    assert parse_count("1e5", "--steps") == 100_000
    assert parse_count("100_000", "--steps") == 100_000
    assert parse_count(7, "n") == 7
    for bad, msg in (
        ("1.5", "whole number"),
        ("x", "integer"),
        ("0", ">= 1"),
        ("inf", "whole number"),
        (True, "integer"),
    ):
        with pytest.raises(QlabError, match=msg):
            parse_count(bad, "n")
    with pytest.raises(QlabError, match="at most 10"):
        parse_count("1e11", "n", maximum=10)
