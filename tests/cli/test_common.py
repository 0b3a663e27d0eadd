"""youbotloc.cli.common.number: numeric flags checked by the config parser's own rules."""

from __future__ import annotations

import argparse

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.cli.common import number
from youbotloc.config.parse import Source, convert
from youbotloc.errors import ConfigError


@pytest.mark.parametrize("text, why", [
    ("nan", "finite"), ("inf", "finite"), ("-inf", "finite"), ("1e999", "finite"),
    ("0", "> 0"), ("-1", "> 0"), ("1e7", "<= 3600"), ("abc", "a number"), ("", "a number"),
])
def test_float_flags_refuse_what_the_config_refuses(text: str, why: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=why):
        number(float, gt=0, max=3600)(text)


@pytest.mark.parametrize("text, why", [("1.5", "an integer"), ("1e3", "an integer"),
                                       ("-1", ">= 0"), ("300", "<= 256"),
                                       ("nan", "an integer")])
def test_int_flags(text: str, why: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=why):
        number(int, min=0, max=256)(text)
    assert number(int, min=0, max=256)(" 12 ") == 12


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_a_flag_and_a_yaml_value_are_judged_alike(x: float) -> None:
    meta = {"min": -10.0, "max": 10.0}
    try:
        want = convert(float, x, ("v",), Source(name="yaml"), meta)
    except ConfigError:
        with pytest.raises(argparse.ArgumentTypeError):
            number(float, min=-10, max=10)(repr(x))
    else:
        assert number(float, min=-10, max=10)(repr(x)) == want


def test_argparse_names_the_flag_on_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from youbotloc.cli import main
    assert main(["run", "--seconds", "nan"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("youbotloc run: error: argument --seconds: expected a finite number")
