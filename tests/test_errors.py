"""The shared number check in couav.errors: what it accepts, and one wording for what it refuses."""

import math

import numpy as np
import pytest

from couav.errors import (
    Problem,
    ValidationError,
    check_number,
    describe,
    is_number,
    number_or_problem,
    number_problem,
)


@pytest.mark.parametrize("v", [0, -3, 2.5, 1e300, -0.0, np.float32(1.5), np.int64(7)])
def test_is_number_accepts_finite_ints_and_floats(v):
    assert is_number(v) is True


@pytest.mark.parametrize(
    "v",
    [
        True,
        False,
        None,
        "1",
        [1],
        math.nan,
        math.inf,
        -math.inf,
        10**400,
        np.bool_(True),
        np.float32("nan"),
        np.array([1.0]),
    ],
)
def test_is_number_refuses_bools_text_nan_inf_and_huge_ints(v):
    assert is_number(v) is False


def test_describe_names_the_kind_of_value():
    assert describe(None) == "null"
    assert describe(True) == "boolean True"
    assert describe("x") == "string 'x'"
    assert describe([1, 2]) == "list [1, 2]"
    assert len(describe("y" * 500)) == 80


@pytest.mark.parametrize(
    "v, kw, message",
    [
        ("x", {}, "must be a number, got string 'x'"),
        (True, {}, "must be a number, got boolean True"),
        (None, {}, "must be a number, got null"),
        (math.nan, {}, "must be a finite number, got nan"),
        (-math.inf, {}, "must be a finite number, got -inf"),
        (10**400, {}, "must be a finite number, got " + "1" + "0" * 39),
        (2.5, {"integer": True}, "must be a whole number, got 2.5"),
        ("3", {"integer": True}, "must be a whole number, got string '3'"),
        (False, {"integer": True}, "must be a whole number, got boolean False"),
        (0, {"lo": 0, "lo_open": True, "hi": 60}, "must be > 0 and <= 60, got 0"),
        (60.5, {"lo": 0, "lo_open": True, "hi": 60.0}, "must be > 0 and <= 60, got 60.5"),
        (-1, {"lo": 0}, "must be >= 0, got -1"),
        (5, {"hi": 5, "hi_open": True}, "must be < 5, got 5"),
        (0.001, {"lo": 0.01, "hi": 60.0}, "must be >= 0.01 and <= 60, got 0.001"),
        (21, {"lo": 0, "hi": 20, "integer": True}, "must be >= 0 and <= 20, got 21"),
    ],
)
def test_number_problem_wording(v, kw, message):
    assert number_problem(v, **kw) == message


@pytest.mark.parametrize(
    "v, kw",
    [
        (0, {"lo": 0}),
        (60, {"lo": 0, "lo_open": True, "hi": 60}),
        (4.0, {"integer": True}),
        (-1e9, {}),
    ],
)
def test_number_problem_none_when_in_range(v, kw):
    assert number_problem(v, **kw) is None


def test_numpy_scalars_are_read_as_python_numbers():
    assert type(check_number(np.float32(0.5), "x")) is float
    assert check_number(np.float64(3.0), "n", integer=True) == 3
    assert type(check_number(np.int64(3), "n", integer=True)) is int
    assert number_problem(np.float32(2.5), integer=True) == "must be a whole number, got 2.5"
    assert number_problem(np.int64(-2), lo=0) == "must be >= 0, got -2"


def test_check_number_returns_float_or_int_and_raises_at_the_path():
    assert check_number(3, "x") == 3.0 and type(check_number(3, "x")) is float
    assert (
        check_number(4.0, "n", integer=True) == 4
        and type(check_number(4.0, "n", integer=True)) is int
    )
    with pytest.raises(ValidationError) as e:
        check_number(0, "cfg.retry_s", lo=0.01, hi=60)
    assert e.value.path == "cfg.retry_s"
    assert str(e.value) == "cfg.retry_s: must be >= 0.01 and <= 60, got 0"


def test_number_or_problem_collects_instead_of_raising():
    problems: list[Problem] = []
    assert number_or_problem("a", "args.lat", problems) is None
    assert number_or_problem(7, "args.n", problems, integer=True) == 7
    assert number_or_problem(95.0, "args.lat", problems, lo=-90, hi=90) is None
    assert problems == [
        Problem("args.lat", "must be a number, got string 'a'"),
        Problem("args.lat", "must be >= -90 and <= 90, got 95"),
    ]
