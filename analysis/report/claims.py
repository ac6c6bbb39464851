"""The claims engine: a paper's claim is a named rule, judged with a null control and a bootstrap.

A :class:`Rule` is a function from evidence (whatever its section measures) to an
:class:`Outcome`: does the rule hold, and what is our value. :func:`judge` runs it three ways:

1. on our data: the outcome;
2. on ``null`` draws, evidence of the same shape that carries no signal (rewards permuted among
   transitions, terrains made exchangeable, learner labels shuffled): the **null pass rate**. A
   rule that passes on more than :data:`NULL_MAX` of null draws could not have failed, so where
   it holds (or holds partly) it can never give "reproduced" or "partly" — its verdict is
   "uninformative" (where it does not hold, our data contradict the claim whatever the null says);
3. on ``bootstrap`` draws, our evidence resampled over its repeats (or runs): the
   **confidence**, the fraction of resamples in which the rule still holds. "reproduced" needs
   at least :data:`CONFIDENCE_MIN`.

Verdict words, one meaning each (:data:`VERDICTS`); graded rules (a number against the paper's
number) state both tolerance bands in their text. The engine knows nothing about any section:
a section defines its rules and its evidence draws and calls :func:`judge`.

Every rule registers itself (:data:`RULES`, :meth:`RuleRegistry.add`) with its section and two
cases, evidence it must hold on and evidence it must not: the report refuses to finish when a
section did not judge one of its registered rules, and the tests run every rule on its cases.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "NULL_MAX",
    "CONFIDENCE_MIN",
    "VERDICTS",
    "Outcome",
    "Effect",
    "Rule",
    "ClaimResult",
    "judge",
    "graded",
    "RULES",
    "RuleRegistry",
]

NULL_MAX = 0.05  # a rule passing on more than this fraction of null draws is uninformative
CONFIDENCE_MIN = 0.9  # bootstrap fraction needed for "reproduced"

VERDICTS = {
    "reproduced": "the rule holds on our data, passes on at most 5 % of null draws, and holds in at least 90 % of "
    "bootstrap resamples (where the evidence has repeats to resample)",
    "partly": "the rule holds on our data but with less than 90 % bootstrap confidence, or a graded rule's value "
    "falls in its second, wider tolerance band (stated in the rule)",
    "differs": "a graded rule's value falls outside both tolerance bands: our number is a different number",
    "not reproduced": "the rule does not hold on our data",
    "uninformative": "the rule holds (or partly holds) on our data but also holds on more than 5 % of null draws: it "
    "could hardly have failed, so its holding says little about the claim",
    "not run in quick mode": "quick mode stops before the budget the claim needs (the row says which); the full "
    "report judges it",
    "inconclusive": "the claim is an effect, and the 95 % interval of our effect contains both no effect and the "
    "paper's effect: the sample cannot decide (the row gives the number of samples 80 % power would need)",
}
Z_95 = 1.959963984540054  # two-sided 95 %
Z_80 = 0.8416212335729143  # one-sided 80 % power


@dataclass(frozen=True)
class Effect:
    """A claim's effect as measured: the estimate, its 95 % interval, the sample, and the paper's effect.

    Attributes:
        estimate: our effect (e.g. the mean paired difference of successes).
        ci95: (low, high) 95 % interval of it.
        n: independent samples behind it (seeds, paired samples).
        paper: the paper's effect in the same units, or None where the paper gives none.
        sd: the per-sample standard deviation, for the sample size 80 % power would need.
    """

    estimate: float
    ci95: tuple[float, float]
    n: int
    paper: float | None = None
    sd: float | None = None

    @property
    def undecided(self) -> bool:
        """The interval contains both no effect (0) and the paper's effect."""
        lo, hi = self.ci95
        return self.paper is not None and lo <= 0.0 <= hi and lo <= self.paper <= hi

    @property
    def n_needed(self) -> int | None:
        """Samples a two-sided 5 % test needs for 80 % power at the paper's effect (normal approximation)."""
        if self.paper is None or self.sd is None or not self.paper or not math.isfinite(self.sd):
            return None
        return max(2, math.ceil(((Z_95 + Z_80) * self.sd / abs(self.paper)) ** 2))

    @classmethod
    def of_mean(cls, samples, paper: float | None = None) -> Effect:
        """The mean of independent samples with its t-interval (normal beyond 30 samples)."""
        x = np.asarray(samples, dtype=np.float64)
        x = x[np.isfinite(x)]
        n = int(x.size)
        if n < 2:
            m = float(x.mean()) if n else math.nan
            return cls(m, (-math.inf, math.inf), n, paper, None)
        from qlab.stats import t_quantile

        sd = float(x.std(ddof=1))
        q = t_quantile(0.975, n - 1)
        half = q * sd / math.sqrt(n)
        m = float(x.mean())
        return cls(m, (m - half, m + half), n, paper, sd)


@dataclass(frozen=True)
class Outcome:
    """What a rule says about one piece of evidence.

    Attributes:
        holds: the rule's strict test (for a graded rule: within the first band).
        ours: our value, as text for the table.
        value: our value as a number where there is one (else None).
        partly: a graded rule's second band (holds is False but the value is close).
    """

    holds: bool
    ours: str
    value: float | None = None
    partly: bool = False
    effect: Effect | None = None  # where the claim is an effect: our estimate, its interval, the paper's


@dataclass(frozen=True)
class Rule:
    """One claim of a paper as a testable rule.

    Attributes:
        key: stable identifier, e.g. "caterpillar.type_d_optimal".
        source: the paper's tag and section, e.g. "[Hara] 4.2".
        claim: what the paper says, in words.
        paper: the paper's value, as text.
        text: the rule in words, every tolerance stated.
        test: evidence -> :class:`Outcome`.
        null: how null draws are made, in words (shown beside the null pass rate).
    """

    key: str
    source: str
    claim: str
    paper: str
    text: str
    test: Callable[[object], Outcome]
    null: str = ""
    why: Callable[[object], str] | None = None  # evidence -> one measured sentence on why the claim missed


@dataclass
class ClaimResult:
    """A judged claim: the row of the claims table and of ``summary.json``."""

    key: str
    source: str
    claim: str
    paper: str
    rule: str
    ours: str
    value: float | None
    verdict: str
    null_pass_rate: float | None
    null_draws: int
    null_model: str
    confidence: float | None
    bootstrap_draws: int
    extra: dict = field(default_factory=dict)
    n: int | None = None  # independent samples behind an effect
    ci95: tuple[float, float] | None = None  # 95 % interval of an effect
    n_needed: int | None = None  # samples 80 % power at the paper's effect would need
    reason: str = ""  # one measured sentence on why the claim missed (its section computes it)

    def to_dict(self) -> dict:
        """JSON-able dict (NaN-free), with the rule's section and whether it is graded (:data:`RULES`)."""
        d = dict(self.__dict__)
        if d["ci95"] is not None:
            d["ci95"] = [None if not math.isfinite(v) else float(v) for v in d["ci95"]]
        if self.key in RULES:
            d["section"], d["graded"] = RULES[self.key].section, RULES[self.key].graded
        for k in ("value", "null_pass_rate", "confidence"):
            if d[k] is not None and not math.isfinite(d[k]):
                d[k] = None
        return d


def _rate(rule: Rule, draws: Iterable[object] | None) -> tuple[float | None, int]:
    if draws is None:
        return None, 0
    hits = n = 0
    for ev in draws:
        n += 1
        hits += bool(rule.test(ev).holds)
    return (hits / n if n else None), n


def judge(
    rule: Rule,
    evidence: object,
    *,
    null: Iterable[object] | None = None,
    bootstrap: Iterable[object] | None = None,
) -> ClaimResult:
    """Judge ``rule`` on ``evidence`` with its null control and bootstrap confidence.

    Args:
        rule: the rule.
        evidence: our data, in the form ``rule.test`` takes.
        null: null draws (same form). None: no null model applies (the verdict says so in the
            table by an empty null column; it can still be "reproduced" only if the rule is a
            graded comparison with the paper's number, whose null is the paper's number itself).
        bootstrap: resampled evidence (same form), or None where there is nothing to resample.
    """
    out = rule.test(evidence)
    null_rate, n_null = _rate(rule, null)
    conf, n_boot = _rate(rule, bootstrap)
    eff = out.effect
    if eff is not None and eff.undecided:
        verdict = "inconclusive"  # the sample cannot tell no effect from the paper's
    elif (out.holds or out.partly) and null_rate is not None and null_rate > NULL_MAX:
        verdict = "uninformative"  # it holds (partly), but it would have held on data without signal too
    elif out.holds:
        verdict = "reproduced" if conf is None or conf >= CONFIDENCE_MIN else "partly"
    elif out.partly:
        verdict = "partly"
    elif out.value is not None and rule.test.__dict__.get("graded"):
        verdict = "differs"
    else:
        verdict = "not reproduced"
    return _row(
        rule,
        ours=out.ours,
        value=out.value,
        verdict=verdict,
        null_pass_rate=null_rate,
        null_draws=n_null,
        confidence=conf,
        bootstrap_draws=n_boot,
        reason=_reason(rule, evidence, verdict, eff),
        n=None if eff is None else eff.n,
        ci95=None if eff is None else (float(eff.ci95[0]), float(eff.ci95[1])),
        n_needed=None if eff is None else eff.n_needed,
    )


def _row(rule: Rule, **judged) -> ClaimResult:
    """A claims-table row: the rule's words and what was judged."""
    words = {"key": rule.key, "source": rule.source, "claim": rule.claim, "paper": rule.paper, "rule": rule.text}
    return ClaimResult(**words, null_model=rule.null, **judged)


def not_run(rule: Rule, why: str) -> ClaimResult:
    """The row of a claim quick mode cannot reach: no verdict about the paper, and why."""
    return _row(
        rule,
        ours="not run",
        value=None,
        verdict="not run in quick mode",
        null_pass_rate=None,
        null_draws=0,
        confidence=None,
        bootstrap_draws=0,
        reason=why,
    )


def kendall_trend(x) -> tuple[float, float]:
    """Mann-Kendall trend test of a series: (Kendall's tau against time, one-sided p-value of a rise).

    Normal approximation of S = sum over i < j of sign(x_j - x_i), variance n (n - 1) (2n + 5) / 18
    (no tie correction), with a continuity correction.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    if n < 3:
        return 0.0, 1.0
    d = np.sign(x[None, :] - x[:, None])
    s = float(np.triu(d, 1).sum())
    var = n * (n - 1) * (2 * n + 5) / 18.0
    z = (s - 1.0) / math.sqrt(var) if s > 0 else (s + 1.0) / math.sqrt(var) if s < 0 else 0.0
    p = 0.5 * math.erfc(z / math.sqrt(2.0))
    return s / (n * (n - 1) / 2.0), p


MISSES = ("not reproduced", "differs", "inconclusive")


def _reason(rule: Rule, evidence, verdict: str, eff: Effect | None) -> str:
    """The measured cause of a miss: the sample's for an undecided effect, else the rule's ``why``."""
    if verdict not in MISSES:
        return ""
    if verdict == "inconclusive" and eff is not None:
        return _undecided_reason(eff)
    return rule.why(evidence) if rule.why is not None else ""


def _undecided_reason(eff: Effect) -> str:
    lo, hi = eff.ci95
    need = f"; about {eff.n_needed} would give 80 % power at the paper's effect" if eff.n_needed else ""
    return (
        f"{eff.n} samples cannot decide: the 95 % interval [{lo:+.3g}, {hi:+.3g}] holds both no effect and the "
        f"paper's {eff.paper:+.3g}{need}"
    )


def numerical_error_pct(ev) -> float:
    """The numerical error (%) an evidence carries: its ``numerical_error_pct`` (attribute or key), else 0."""
    v = ev.get("numerical_error_pct", 0.0) if isinstance(ev, dict) else getattr(ev, "numerical_error_pct", 0.0)
    return float(v) if v is not None and math.isfinite(float(v)) else 0.0


def graded(value_of: Callable[[object], float], paper: float, rel: float, fmt: str = "{:.2f}", unit: str = ""):
    """A graded test: within ``rel`` of ``paper`` holds, within ``2 * rel`` is "partly", else "differs".

    Both bands are widened by the evidence's numerical error (:func:`numerical_error_pct`: the
    stored numerics check of the database it comes from), so a number that the step size alone
    could move across a band's edge is not judged by it.

    Returns a test function (evidence -> Outcome) marked as graded for :func:`judge`.
    """

    def test(ev) -> Outcome:
        v = float(value_of(ev))
        if not math.isfinite(v):
            return Outcome(False, "no value", None)
        d = abs(v - paper) / abs(paper)
        err = numerical_error_pct(ev) / 100.0
        return Outcome(
            d <= rel + err, (fmt.format(v) + (f" {unit}" if unit else "")).strip(), v, partly=d <= 2 * rel + err
        )

    test.graded = True
    return test


@dataclass(frozen=True)
class Registered:
    """A rule with its section, and evidence it must hold on (``holds``) and must not (``fails``).

    The cases are functions building the evidence (in the form the rule's test takes), so none is
    built unless a test asks for it.
    """

    rule: Rule
    section: str
    holds: Callable[[], object]
    fails: Callable[[], object]

    @property
    def graded(self) -> bool:
        """Whether the rule is a graded comparison with the paper's number (:func:`graded`)."""
        return bool(getattr(self.rule.test, "graded", False))


class RuleRegistry:
    """Every rule of the report by key, with its section and its cases (like the sections' registry)."""

    def __init__(self):
        self._items: dict[str, Registered] = {}

    def add(self, rule: Rule, *, section: str, holds: Callable[[], object], fails: Callable[[], object]) -> Rule:
        """Register ``rule`` under its key for ``section``; returns the rule (so a module keeps using it)."""
        old = self._items.get(rule.key)
        if old is not None and (old.rule.text != rule.text or old.section != section):
            raise ValueError(f"report rule {rule.key!r} registered twice")
        self._items[rule.key] = Registered(rule, section, holds, fails)
        return rule

    def of(self, section: str) -> list[Rule]:
        """The rules of ``section``, in registration order."""
        return [r.rule for r in self._items.values() if r.section == section]

    def __getitem__(self, key: str) -> Registered:
        return self._items[key]

    def __contains__(self, key: str) -> bool:
        return key in self._items

    def __iter__(self):
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def missing(self, section: str, judged: Iterable[str]) -> list[str]:
        """The keys of ``section``'s registered rules that are not among ``judged``."""
        have = set(judged)
        return [r.key for r in self.of(section) if r.key not in have]


RULES = RuleRegistry()


def rng_stream(seed: int, key: str) -> np.random.Generator:
    """A generator for the draws of one rule: the same seed and key give the same draws."""
    digest = [ord(c) for c in key]
    return np.random.default_rng(np.random.SeedSequence([int(seed), *digest]))
