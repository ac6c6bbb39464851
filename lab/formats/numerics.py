"""The numerics check stored with a reward database (root attr ``numerics_check``).

How far a database's numbers move when its physics is refined (half the step, twice the solver
iterations); measured by ``qlab build --check-numerics`` (docs/numerics.md). This module is the
record: its fields, the declared criterion and how it is printed.
"""

from __future__ import annotations

import dataclasses
import math

from qlab.errors import QlabError

ATTR = "numerics_check"
CHECK_FORMAT = "qlab-numerics-check"
CHECK_VERSION = 1
CYCLE_TOLERANCE_PCT = 2.5  # the criterion: no top-ten cycle's speed moves more than this
TRANSITION_TOLERANCE_SE = 1.0  # and the median transition by at most one standard error of its mean


@dataclasses.dataclass(frozen=True)
class NumericsCheck:
    """What the numerics check measured (stored in a database as the root attr ``numerics_check``)."""

    time_step: float  # s, the database's
    solver_iterations: int
    pile_model: str
    reference_time_step: float  # s
    reference_solver_iterations: int
    transitions: int  # sampled transitions compared
    transition_error_se: float  # median |change of dx| / standard error of the database's mean
    transition_error_sd: float  # the same in repeat standard deviations
    within_2se: float  # fraction of sampled transitions that moved by at most 2 standard errors
    cycles: tuple  # ({"cycle", "mm_per_step", "reference_mm_per_step", "change_pct"}, ...)
    cycle_error_pct: float  # largest |change| of a top cycle's speed, %
    reproduces_database_mm: float  # max |base run - database repeat 0| over the sample, mm

    @property
    def passes(self) -> bool:
        """True if the database's settings meet the declared convergence criterion."""
        return self.cycle_error_pct <= CYCLE_TOLERANCE_PCT and self.transition_error_se <= TRANSITION_TOLERANCE_SE

    def to_dict(self) -> dict:
        """JSON-able dict, with the criterion and its verdict."""
        d = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in dataclasses.asdict(self).items()
        }
        d["cycles"] = list(self.cycles)
        return {
            "format": CHECK_FORMAT,
            "format_version": CHECK_VERSION,
            **d,
            "criterion": {"cycle_error_pct": CYCLE_TOLERANCE_PCT, "transition_error_se": TRANSITION_TOLERANCE_SE},
            "passes": self.passes,
        }

    @classmethod
    def from_dict(cls, d: dict) -> NumericsCheck:
        """Inverse of :meth:`to_dict` (the stored attr)."""
        if not isinstance(d, dict) or d.get("format") != CHECK_FORMAT:
            raise QlabError("the stored numerics check is not a qlab numerics check")
        names = [f.name for f in dataclasses.fields(cls)]
        try:
            return cls(**{n: (tuple(d[n]) if n == "cycles" else math.nan if d[n] is None else d[n]) for n in names})
        except KeyError as exc:
            raise QlabError(f"the stored numerics check lacks {exc.args[0]}") from None

    def certificate_holds(self, cert: dict) -> bool:
        """Whether an adaptive certificate's bracket still holds with every cycle moved by the error.

        ``cert`` is the stored certificate (``lower`` L, ``upper`` U, ``tolerance``): with the
        cycles' speeds uncertain by e = ``cycle_error_pct`` / 100, the worst case is L (1 - e)
        against U (1 + e), certified when L (1 - e) > 0 and U (1 + e) - L (1 - e) <= tolerance L (1 - e).
        """
        lo, hi, tol = cert.get("lower"), cert.get("upper"), cert.get("tolerance")
        if lo is None or hi is None or tol is None or not cert.get("certified"):
            return False
        e = self.cycle_error_pct / 100.0
        low = lo * (1 - e)
        return low > 0 and hi * (1 + e) - low <= tol * low

    def lines(self) -> list[str]:
        """Human-readable summary lines (``qlab show``, ``qlab build --check-numerics``)."""
        verdict = "meets" if self.passes else "does NOT meet"
        worst = max(self.cycles, key=lambda c: abs(c["change_pct"])) if self.cycles else None
        at = ""
        if worst:
            at = f" ({worst['cycle']}, {worst['mm_per_step']:.2f} -> {worst['reference_mm_per_step']:.2f} mm/step)"
        return [
            f"numerics: 1/{1 / self.time_step:.0f} s, {self.solver_iterations} iterations, carpet {self.pile_model} "
            f"against 1/{1 / self.reference_time_step:.0f} s, {self.reference_solver_iterations} iterations: "
            f"{verdict} the criterion (cycles <= {CYCLE_TOLERANCE_PCT:g} %, median transition <= "
            f"{TRANSITION_TOLERANCE_SE:g} SE)",
            (
                f"  transitions ({self.transitions}): median change {self.transition_error_se:.2f} SE of the mean "
                f"({self.transition_error_sd:.2f} repeat sd), {100 * self.within_2se:.0f} % within 2 SE"
                if self.transitions
                else "  transitions: none sampled (an adaptive build has no tours; its certificate's cycles are)"
            ),
            f"  {len(self.cycles)} cycles: worst change {self.cycle_error_pct:.2f} %" + at,
        ]
