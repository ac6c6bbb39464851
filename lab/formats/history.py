"""The history check stored with a reward database (root attr ``history_check``).

The papers' method averages each posture-to-posture transition over every posture it was reached
from. The history check asks, for every transition, whether its travel depends on that
predecessor beyond the repeat spread, and whether its samples fall into two regimes; it is
computed by :func:`qlab.measure.history.check_history` from the database's samples and its
build's tours (docs/history.md). This module is the record: its fields and how it is printed.
"""

from __future__ import annotations

import dataclasses
import math

from qlab.errors import QlabError

ATTR = "history_check"
CHECK_FORMAT = "qlab-history-check"
CHECK_VERSION = 1
FDR = 0.05  # Benjamini-Hochberg false discovery rate of the predecessor flags, per measure
PERMUTATION_GUARD = 0.01  # and a flag needs a permutation p-value at most this
MULTIMODAL_SPLIT_R2 = 0.8  # a two-regime split must explain this share of a transition's variance
MULTIMODAL_GAP_SD = 4.0  # and leave a gap of this many pooled within-regime standard deviations
MULTIMODAL_GAP_SCALE = 0.01  # and of at least this fraction of the measure's scale
MULTIMODAL_GAP_MIN = 0.1  # and of at least this much (mm): smaller regimes are below any rig's resolution


@dataclasses.dataclass(frozen=True)
class MeasureHistory:
    """The history check of one measure (dx or dy) of a database.

    Attributes:
        measure: "dx" or "dy".
        unit: its unit ("mm").
        tested: transitions with enough samples from enough kinds of predecessor to test.
        flagged: transitions whose travel depends on the predecessor (Benjamini-Hochberg at
            :data:`FDR` over the permutation p-values).
        multimodal: transitions whose samples fall into two regimes.
        variance_share: share of the database's within-transition variance (summed over every
            tested transition) that the predecessor explains in the flagged transitions.
        rows: per flagged or multimodal transition: ``{"from", "to", "r2", "p", "p_perm", "flag",
            "multimodal", "regimes"}`` (``r2``: the share of its variance the predecessor explains,
            ``p`` its F-test p-value, ``p_perm`` its permutation p-value; ``regimes``: the two
            regimes' means, or None), worst first.
    """

    measure: str
    unit: str
    tested: int
    flagged: int
    multimodal: int
    variance_share: float
    rows: tuple

    def to_dict(self) -> dict:
        """JSON-able dict."""
        d = dataclasses.asdict(self)
        d["rows"] = list(self.rows)
        if not math.isfinite(d["variance_share"]):
            d["variance_share"] = None
        return d


@dataclasses.dataclass(frozen=True)
class HistoryCheck:
    """What the history check found (stored in a database as the root attr ``history_check``).

    Attributes:
        features: what the predecessor is described by (the direction each enabled joint came
            from, and whether the transition started from a settle).
        permutations: permutations per transition of the p-values.
        measures: one :class:`MeasureHistory` per measure checked.
    """

    features: str
    permutations: int
    measures: tuple[MeasureHistory, ...]

    def to_dict(self) -> dict:
        """JSON-able dict, with the thresholds it used."""
        return {
            "format": CHECK_FORMAT,
            "format_version": CHECK_VERSION,
            "features": self.features,
            "permutations": self.permutations,
            "thresholds": {
                "fdr": FDR,
                "permutation_guard": PERMUTATION_GUARD,
                "multimodal_split_r2": MULTIMODAL_SPLIT_R2,
                "multimodal_gap_sd": MULTIMODAL_GAP_SD,
                "multimodal_gap_scale": MULTIMODAL_GAP_SCALE,
                "multimodal_gap_min": MULTIMODAL_GAP_MIN,
            },
            "measures": [m.to_dict() for m in self.measures],
        }

    @classmethod
    def from_dict(cls, d: dict) -> HistoryCheck:
        """Read a stored record (a QlabError names what is wrong)."""
        try:
            if d.get("format") != CHECK_FORMAT:
                raise ValueError("not a history check")
            if int(d.get("format_version", 0)) > CHECK_VERSION:
                raise ValueError(f"format version {d['format_version']} is newer than this qlab reads")
            measures = []
            for m in d["measures"]:
                share = m["variance_share"]
                measures.append(
                    MeasureHistory(
                        str(m["measure"]),
                        str(m["unit"]),
                        int(m["tested"]),
                        int(m["flagged"]),
                        int(m["multimodal"]),
                        math.nan if share is None else float(share),
                        tuple(dict(r) for r in m["rows"]),
                    )
                )
            return cls(str(d["features"]), int(d["permutations"]), tuple(measures))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise QlabError(f"the stored history check is malformed ({exc})") from None

    def measure(self, name: str) -> MeasureHistory | None:
        """The check of measure ``name``, or None."""
        return next((m for m in self.measures if m.measure == name), None)

    def flagged_transitions(self, measure: str = "dx") -> list[tuple[int, int]]:
        """(from, to) of every transition flagged as history-dependent or multimodal in ``measure``."""
        m = self.measure(measure)
        return [] if m is None else [(int(r["from"]), int(r["to"])) for r in m.rows]

    def summary_lines(self, worst: int = 3) -> list[str]:
        """Lines for ``qlab show``: per measure the counts, the variance share and the worst rows."""
        out = []
        for m in self.measures:
            if m.tested == 0:
                out.append(f"{m.measure}: not testable (a transition needs 6 executions: build at least 6 repeats)")
                continue
            share = f"{100 * m.variance_share:.1f} %" if math.isfinite(m.variance_share) else "n/a"
            out.append(
                f"{m.measure}: {m.flagged} of {m.tested} transitions depend on the posture before them "
                f"(false discovery rate {FDR:g}), explaining {share} of the within-transition variance; "
                f"{m.multimodal} with two regimes"
            )
            for r in m.rows[:worst]:
                what = []
                if r["flag"]:
                    what.append(f"predecessor explains {100 * r['r2']:.0f} % (p {r['p']:.3g})")
                if r["multimodal"]:
                    lo, hi = r["regimes"]
                    what.append(f"regimes {lo:.2f} and {hi:.2f} {m.unit}")
                out.append(f"  {r['from']} -> {r['to']}: " + "; ".join(what))
        return out
