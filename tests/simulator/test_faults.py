import pytest

from dbc.states import STATES, Fault, FaultFamily, state_by_slug
from simulator.faults import parse_fault


def test_table1_order_and_magnitudes():
    assert len(STATES) == 17
    assert [s.index for s in STATES] == list(range(17))
    assert STATES[0].family is FaultFamily.NONE
    assert [s.magnitude for s in STATES[1:5]] == [0.05, 0.10, 0.15, 0.20]
    assert [s.magnitude for s in STATES[5:9]] == [0.25, 0.50, 0.75, 1.00]
    assert all(s.family is FaultFamily.EGR for s in STATES[5:9])
    assert [s.magnitude for s in STATES[9:13]] == [1.2, 1.1, 0.9, 0.8]
    assert all(s.family is FaultFamily.TEMP_SENSOR for s in STATES[9:13])
    assert [s.magnitude for s in STATES[13:17]] == [1.2, 1.1, 0.9, 0.8]
    assert all(s.family is FaultFamily.PRESSURE_SENSOR for s in STATES[13:17])


def test_size_percent():
    assert state_by_slug("leak-15").size_percent == pytest.approx(15.0)
    assert state_by_slug("egr-100-closed").size_percent == pytest.approx(100.0)
    assert state_by_slug("pressure-under-20").size_percent == pytest.approx(-20.0)
    assert STATES[0].size_percent == 0.0


@pytest.mark.parametrize(
    ("text", "family", "magnitude", "onset"),
    [
        ("leak:0.10@20s", FaultFamily.LEAK, 0.10, 20.0),
        ("egr:0.5@20s", FaultFamily.EGR, 0.5, 20.0),
        ("pressure-sensor:1.2@20s", FaultFamily.PRESSURE_SENSOR, 1.2, 20.0),
        ("temp-sensor:0.85", FaultFamily.TEMP_SENSOR, 0.85, 0.0),
        ("egr-50-closed@5", FaultFamily.EGR, 0.5, 5.0),
        ("Leakage 10%@3s", FaultFamily.LEAK, 0.10, 3.0),
    ],
)
def test_parse_fault(text, family, magnitude, onset):
    assert parse_fault(text) == Fault(family, magnitude, onset)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("valve:0.1@2s", "unknown fault family"),
        ("leak:abc", "bad fault size"),
        ("leak:0.1@soon", "bad fault onset"),
        ("leak:1.5", "outside"),
        ("leak-7", "unknown engine state"),
    ],
)
def test_parse_fault_errors_name_the_problem(text, message):
    with pytest.raises(ValueError, match=message):
        parse_fault(text)
