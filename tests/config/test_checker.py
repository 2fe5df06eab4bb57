"""The field checker (config/checker.py): each value type accepted as written, a bad value refused in one line
naming the file, the field and the fix."""

from __future__ import annotations

import math

import pytest

from artic_est.config.checker import _Checker
from artic_est.errors import ConfigError

CHECK = _Checker("model.yaml")


def refusal(call, *args) -> str:
    """The message of the ConfigError `call(*args)` raises, checked to be one line starting with the file name."""
    with pytest.raises(ConfigError) as error:
        call(*args)
    message = str(error.value)
    assert message.startswith("model.yaml: ") and "\n" not in message
    return message


@pytest.mark.parametrize(("written", "value"), [(3, 3.0), (-0.25, -0.25), ("2e4", 2e4), (" 1.5E-3 ", 1.5e-3), (".5", 0.5)])
def test_numbers_are_read_as_written_even_as_yaml_strings(written, value):
    assert CHECK.number(written, "noise.jerk_psd") == value


@pytest.mark.parametrize("value", [True, "abc", math.nan, math.inf, None, [1.0]])
def test_a_value_that_is_no_finite_number_is_refused_naming_the_field(value):
    message = refusal(CHECK.number, value, "segments[0].init")
    assert message.startswith("model.yaml: segments[0].init: ") and "not a finite number; write a number" in message


def test_a_negative_std_is_refused_and_zero_holds_the_value():
    assert CHECK.std(0, "markers.m1.std") == 0.0
    assert "markers.m1.std: std -0.1 is negative; write 0 to hold the value" in refusal(CHECK.std, -0.1, "markers.m1.std")


def test_a_vector_has_its_length_and_each_element_is_named():
    assert CHECK.vector([1, "2e0", 3.5], "base.prior.xyz") == (1.0, 2.0, 3.5)
    assert CHECK.vector([0.1, 0.2], "coupling", n=2) == (0.1, 0.2)
    assert "base.prior.xyz: has 2 values; write exactly 3" in refusal(CHECK.vector, [1, 2], "base.prior.xyz")
    assert "base.prior.xyz: 'x' is not a list; write 3 numbers" in refusal(CHECK.vector, "x", "base.prior.xyz")
    assert "base.prior.xyz[1]: 'y' is not a finite number" in refusal(CHECK.vector, [1, "y", 3], "base.prior.xyz")


def test_a_scalar_stands_for_three_equal_values():
    assert CHECK.vector_or_scalar(0.05, "base.prior.std_xyz") == (0.05, 0.05, 0.05)
    assert CHECK.vector_or_scalar([0.1, 0.2, 0.3], "base.prior.std_xyz") == (0.1, 0.2, 0.3)


def test_unknown_keys_get_the_closest_valid_one_or_the_list():
    allowed = ("link", "offset", "std")
    assert CHECK.keys({"link": "a", "std": 0.1}, allowed, "markers.m1") == {"link": "a", "std": 0.1}
    assert "markers.m1.ofset: unknown key; did you mean 'offset'?" in refusal(CHECK.keys, {"ofset": 0}, allowed, "markers.m1")
    assert "markers.m1.zzz: unknown key; valid keys are ['link', 'offset', 'std']" in refusal(CHECK.keys, {"zzz": 0}, allowed, "markers.m1")
    assert "top level: expected a mapping of ['link', 'offset', 'std'], got list" in refusal(CHECK.keys, [1], allowed, "")


def test_a_name_must_be_among_the_valid_ones():
    links = ("metacarpal", "proximal", "distal")
    assert CHECK.name_in("distal", links, "markers.m1.link", "link") == "distal"
    message = refusal(CHECK.name_in, "proximall", links, "markers.m1.link", "link")
    assert "markers.m1.link: 'proximall' is not a link of the URDF (did you mean 'proximal'?)" in message
    assert "valid links: ['metacarpal', 'proximal', 'distal']" in message
    assert "(did you mean" not in refusal(CHECK.name_in, "wrist", links, "markers.m1.link", "link")
