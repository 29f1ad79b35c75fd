"""The shared integer check: what it accepts, what it returns, and the words of its refusal."""

import re

import numpy as np
import pytest

from brl_mujoco.validation import check_integer, check_number, is_integer


@pytest.mark.parametrize("value", [3, np.int64(3), np.int32(3)])
def test_check_integer_accepts_python_and_numpy_integers_and_returns_an_int(value):
    out = check_integer(value, "n", 1)
    assert out == 3 and type(out) is int


@pytest.mark.parametrize("value", [True, 2.0, "2", None, 0, -1, np.float64(2.0)])
def test_check_integer_refuses_non_integers_bools_and_values_below_the_minimum(value):
    with pytest.raises(ValueError, match=f"^{re.escape(f'fn: n must be an integer >= 1, got {value!r}')}$"):
        check_integer(value, "n", 1, context="fn: ")


def test_check_integer_states_its_note_after_the_rule():
    with pytest.raises(ValueError, match=r"start_curriculum must be an integer >= 0 \(episodes; 0: off\), got -2"):
        check_integer(-2, "start_curriculum", 0, note="episodes; 0: off")
    assert check_integer(0, "start_curriculum", 0) == 0


def test_is_integer_checks_the_minimum_only_when_given():
    assert is_integer(-5) and is_integer(np.int8(-5)) and not is_integer(-5, 0)
    assert not is_integer(False) and not is_integer(1.0)


def test_check_number_accepts_reals_at_or_above_the_minimum_and_names_the_rule():
    assert check_number(np.float32(0.5), "optimism") == 0.5 and check_number(0, "optimism") == 0.0
    for bad in (-0.1, True, "0.1", None):
        with pytest.raises(ValueError, match=re.escape(f"lookahead optimism must be a number >= 0, got {bad!r}")):
            check_number(bad, "optimism", context="lookahead ")
