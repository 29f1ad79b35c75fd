"""Summaries over seeds: the median and interquartile range of one figure of many runs.

The rule, the same in sweeps, grid searches and benchmarks:

* None or +inf is "not reached" (a run that never solved, never reached 95%, never reached the
  goal): slower or worse than every number, so it sorts above them all. A quantile that falls
  on, or interpolates towards, such a run is itself not reached (+inf): a median is "unsolved"
  unless more than half the runs got there.
* NaN is "not measured"; any NaN makes every quantile NaN (the caller decides what it means).
* Quantiles are numpy's default linear interpolation between order statistics (an even number
  of runs: the median is the mean of the middle two).
* No values: every quantile NaN.

`Quartiles.to_json` gives the JSON form: not-reached and NaN both as null (strict JSON has
neither), and ``n``, the number of runs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Quartiles", "finite_or_none", "median", "quartiles"]

# A stand-in for +inf inside np.percentile: interpolating towards inf gives inf - inf = NaN,
# towards this a number far above any figure, read back as not reached.
_HUGE = 1e300


@dataclass(frozen=True)
class Quartiles:
    """Median and interquartile range of one figure over runs (see the module docstring for the rule).

    Attributes:
        median, q25, q75: the 50th, 25th and 75th percentiles; +inf where not reached, NaN
            where a value was NaN or there were none.
        n: how many values they are over.
    """

    median: float
    q25: float
    q75: float
    n: int

    def to_json(self) -> dict[str, Any]:
        """``{"median", "q25", "q75", "n"}`` with None for a not-reached or NaN quantile."""
        return {"median": finite_or_none(self.median), "q25": finite_or_none(self.q25),
                "q75": finite_or_none(self.q75), "n": self.n}  # fmt: skip


def finite_or_none(x: float | None) -> float | None:
    """`x` as a float, or None where it is None, infinite or NaN."""
    return None if x is None or not math.isfinite(x) else float(x)


def quartiles(values: Iterable[float | None]) -> Quartiles:
    """The median and quartiles of `values`, None and +inf counting as not reached.

    Args:
        values: one figure per run: a number, or None (or +inf) where the run never reached it.

    Returns:
        The `Quartiles` (module docstring: the rule).
    """
    x = np.array([math.inf if v is None else v for v in values], dtype=float)
    if len(x) == 0:
        return Quartiles(math.nan, math.nan, math.nan, 0)
    q = np.percentile(np.where(np.isposinf(x), _HUGE, x), [50, 25, 75])
    # A quartile's interpolation weight is a multiple of 1/4: towards a stand-in, it lands >= _HUGE / 4.
    q = np.where(q >= _HUGE / 8, math.inf, q)
    return Quartiles(float(q[0]), float(q[1]), float(q[2]), len(x))


def median(values: Iterable[float | None]) -> float:
    """The median of `values` under the same rule as `quartiles` (+inf: not reached)."""
    return quartiles(values).median
