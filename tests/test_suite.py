"""The test suite's own rules (conftest.py): property tests are derandomised."""

from hypothesis import given, settings
from hypothesis import strategies as st

DRAWN: list[list[int]] = []


def test_the_hypothesis_profile_is_derandomised():
    assert settings.default.derandomize
    assert settings.default.database is None


@settings(max_examples=5)
@given(x=st.integers(0, 10**9))
def _draw(x):
    DRAWN[-1].append(x)


def test_a_property_test_draws_the_same_examples_twice():
    """Its own @settings (max_examples only) keep the profile's derandomisation."""
    for _ in range(2):
        DRAWN.append([])
        _draw()
    assert DRAWN[0] == DRAWN[1] and len(DRAWN[0]) == 5
