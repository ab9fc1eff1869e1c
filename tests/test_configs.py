from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ruanvision.configs import (
    SEGMENT_STATES,
    Configuration,
    all_configurations,
    check_mask,
    is_safe_mask,
    parse_configurations,
    parse_spring,
    spring_names,
)
from ruanvision.errors import ConfigurationError, UnsafeConfigurationError


def test_sweep_has_49_distinct_safe_configurations_for_two_segments():
    configs = list(all_configurations(2))
    assert len(configs) == 49
    assert len({c.mask for c in configs}) == 49
    assert configs[0].code == "0/0" and configs[-1].code == "CA/CA"
    assert all(is_safe_mask(c.mask, 2) for c in configs)


def test_seven_to_the_n():
    assert sum(1 for _ in all_configurations(3)) == 343
    assert sum(1 for _ in all_configurations(1)) == 7


def test_bitmask_follows_the_spec():
    # bit 3*(k-1)+j is spring j (A=0, B=1, C=2) of segment k
    assert Configuration.parse("A/0").mask == 0b000001
    assert Configuration.parse("0/A").mask == 0b001000
    assert Configuration.parse("A/BC").mask == 0b110001
    assert Configuration.parse("CA/0").mask == 0b101
    assert Configuration.parse("A/BC").springs == ("1A", "2B", "2C")
    assert Configuration.parse("0/0/AB").spring_vector() == (0, 0, 0, 0, 0, 0, 1, 1, 0)


@given(st.lists(st.sampled_from(SEGMENT_STATES), min_size=1, max_size=4))
def test_code_mask_springs_round_trip(states):
    c = Configuration(tuple(states))
    n = len(states)
    assert Configuration.parse(c.code, n) == c
    assert Configuration.from_mask(c.mask, n) == c
    assert Configuration.from_springs(c.springs, n) == c


@pytest.mark.parametrize("code", ["ABC/0", "0/CBA", "BAC"])
def test_three_springs_of_a_segment_are_refused(code):
    with pytest.raises(UnsafeConfigurationError, match="all three springs"):
        Configuration.parse(code)


def test_unsafe_masks_are_refused():
    with pytest.raises(UnsafeConfigurationError, match="segment 2"):
        check_mask(0b111000, 2)
    with pytest.raises(ConfigurationError, match="beyond"):
        check_mask(1 << 6, 2)
    with pytest.raises(ConfigurationError):
        check_mask(-1, 2)


@pytest.mark.parametrize(("code", "message"), [
    ("AC/0", "written 'CA'"),
    ("D/0", "not a segment state"),
    ("A", "has 1 segment"),
    ("", "not a configuration code"),
])
def test_malformed_codes_say_what_is_wrong(code, message):
    with pytest.raises(ConfigurationError, match=message):
        Configuration.parse(code, 2)


def test_lowercase_and_spaces_are_accepted():
    assert Configuration.parse(" a / bc ").code == "A/BC"


def test_configuration_lists():
    assert [c.code for c in parse_configurations("A/0,AB/C", 2)] == ["A/0", "AB/C"]
    with pytest.raises(ConfigurationError, match="twice"):
        parse_configurations("A/0,A/0", 2)


def test_spring_names():
    assert spring_names(2) == ("1A", "1B", "1C", "2A", "2B", "2C")
    assert parse_spring("2b") == (2, 1)
    with pytest.raises(ConfigurationError):
        parse_spring("2D")
