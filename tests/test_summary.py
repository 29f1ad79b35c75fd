"""brl_mujoco.summary: median and IQR over seeds, unsolved runs counting as never."""

from __future__ import annotations

import math

import numpy as np
import pytest

from brl_mujoco.summary import Quartiles, finite_or_none, median, quartiles


def test_solved_values_are_numpy_percentiles():
    values = [4.0, 1.0, 7.0, 2.0]
    q = quartiles(values)
    assert (q.median, q.q25, q.q75) == tuple(np.percentile(values, [50, 25, 75]))
    assert (q.median, q.q25, q.q75, q.n) == (3.0, 1.75, 4.75, 4)  # by hand: 1 2 | 4 7
    assert quartiles([1, 2, 3, 4, 5]) == Quartiles(3.0, 2.0, 4.0, 5)


def test_unsolved_runs_count_as_slower_than_every_solved_one():
    # sorted 2, 4, never, never, never: the median and q75 fall on unsolved runs, q25 on 4
    q = quartiles([2, None, 4, None, None])
    assert math.isinf(q.median) and q.q25 == 4.0 and math.isinf(q.q75) and q.n == 5
    assert quartiles([3, None, 5]).median == 5.0  # 3, 5, never
    assert quartiles([3, math.inf, 5]) == quartiles([3, None, 5])  # +inf is the same as None


def test_interpolating_towards_an_unsolved_run_is_unsolved():
    # 1, 2, never, never: numpy would interpolate the median between 2 and inf (inf, or NaN at weight 0)
    q = quartiles([1, 2, None, None])
    assert math.isinf(q.median) and q.q25 == pytest.approx(np.percentile([1, 2], 75)) and math.isinf(q.q75)
    q = quartiles([1, 2, 3, None])  # q75 between 3 and never
    assert (q.median, q.q25) == (2.5, 1.75) and math.isinf(q.q75)


def test_nan_and_no_values_give_nan():
    assert all(math.isnan(v) for v in (quartiles([1.0, math.nan, 2.0]).median, quartiles([math.nan]).q25))
    empty = quartiles([])
    assert empty.n == 0 and all(math.isnan(v) for v in (empty.median, empty.q25, empty.q75))


def test_median_and_the_json_form():
    assert median([1, 2, None]) == 2.0 and math.isinf(median([1, None, None]))
    assert quartiles([1, None, None, 4]).to_json() == {"median": None, "q25": 3.25, "q75": None, "n": 4}
    assert quartiles([]).to_json() == {"median": None, "q25": None, "q75": None, "n": 0}
    assert [finite_or_none(v) for v in (1, 2.5, None, math.inf, -math.inf, math.nan)] == [1.0, 2.5, None, None, None,
                                                                                         None]  # fmt: skip
