"""windfarm_apc/base/quantities.py: the numeric checks name the field and the bound."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from windfarm_apc.base import quantities
from windfarm_apc.base.quantities import MW


def test_number_takes_numbers_and_names_what_is_wrong() -> None:
    assert quantities.number("x", np.float32(2.5), minimum=0.0) == 2.5
    assert quantities.number("x", 3, above=2.0) == 3.0
    for bad, message in (
        (True, "x must be a number"),
        ("1.0", "x must be a number"),
        (float("nan"), "x must be finite"),
        (-1.0, "x must be >= 0.0"),
    ):
        with pytest.raises(ValueError, match=message):
            quantities.number("x", bad, minimum=0.0)
    with pytest.raises(ValueError, match=r"dt_s must be > 0\.0, got 0\.0"):
        quantities.number("dt_s", 0.0, above=0.0)


def test_finite_reads_what_float_reads_but_a_bool() -> None:
    assert quantities.finite("origin_m", "12.5") == 12.5
    for bad in (False, "north", None, float("inf")):
        with pytest.raises(ValueError, match="origin_m must be"):
            quantities.finite("origin_m", bad)


def test_the_argparse_types_say_why() -> None:
    assert quantities.positive_arg("0.1") == 0.1
    assert quantities.non_negative_arg("0") == 0.0
    for parse, text, message in (
        (quantities.finite_arg, "abc", "must be a number"),
        (quantities.finite_arg, "nan", "must be a finite number"),
        (quantities.positive_arg, "0", "must be > 0"),
        (quantities.non_negative_arg, "-1", "must be >= 0"),
    ):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            parse(text)


def test_one_megawatt() -> None:
    assert 9 * MW == 9e6
