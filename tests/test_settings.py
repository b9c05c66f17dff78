"""harness.core.settings: the one place a plugin's settings are checked, one message shape."""

import pytest

from harness.core.errors import ConfigError
from harness.core.settings import check, check_choice, check_known, check_number


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: check_known("x", {"a": 1, "b": 2}, ["a"]), "unknown x setting(s) ['b']; valid: ['a']"),
        (lambda: check_known("x", {"b": 2}, []), "unknown x setting(s) ['b']; valid: none"),
        (lambda: check_number("x", "n", 0, 1, integer=True), "x: n must be a whole number ≥ 1, got 0"),
        (lambda: check_number("x", "n", True, 1, integer=True), "x: n must be a whole number ≥ 1, got True"),
        (lambda: check_number("x", "r", 2.5, 0, 1), "x: r must be a number in [0, 1], got 2.5"),
        (lambda: check_number("x", "r", float("nan"), 0), "x: r must be a number ≥ 0, got nan"),
        (lambda: check_number("x", "r", "abc", 0), "x: r must be a number ≥ 0, got 'abc'"),
        (lambda: check_number(None, "d", -1, 0, 1, optional=True), "d must be a number in [0, 1] (or absent), got -1"),
        (lambda: check_choice("x", "w", "z", ("a", "b")), "x: w must be 'a' or 'b', got 'z'"),
        (lambda: check_choice("x", "w", "z", ("a", "b", "c")), "x: w must be 'a', 'b' or 'c', got 'z'"),
        (lambda: check("x", "l", [], lambda v: len(v) > 0, "a list of layer widths"), "x: l must be a list of"),
    ],
)
def test_a_bad_setting_is_one_line_naming_plugin_setting_and_value(call, message):
    with pytest.raises(ConfigError) as e:
        call()
    assert str(e.value).startswith(message)


def test_good_settings_pass():
    check_known("x", {"a": 1}, ["a", "b"])
    check_number("x", "n", 3, 1, integer=True)
    check_number("x", "r", 0.5, 0, 1)
    check_number("x", "d", None, 0, 1, optional=True)
    check_choice("x", "w", "a", ("a", "b"))
