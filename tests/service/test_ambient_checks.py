"""Plausibility of the baro and ambient temperature signals: each check on its own, with the
healthy cases a real, quantised sensor gives (which must pass) next to the faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbc.j2012 import DESCRIPTIONS, Dtc
from service.features.ambient_checks import (
    AMBIENT_DTC_TEXTS,
    AmbientCheck,
    AmbientTemperaturePlausibility,
    BaroPlausibility,
    CheckStatus,
)

PERIOD_S = 0.5


def _quantised(value: float, quantum: float) -> float:
    return round(value / quantum) * quantum


def _statuses(check: AmbientCheck) -> dict[str, CheckStatus]:
    return {v.check: v.status for v in check.verdicts}


def test_dtc_texts_are_j2012_codes_and_agree_with_the_codec_table() -> None:
    for code, text in AMBIENT_DTC_TEXTS.items():
        assert str(Dtc.parse(code)) == code
        assert DESCRIPTIONS[code] == text


# --- baro -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "check", "dtc"),
    [(0.45, "range_low", "P2228"), (1.15, "range_high", "P2229"), (math.nan, "circuit", "P2226")],
)
def test_baro_out_of_range(value: float, check: str, dtc: str) -> None:
    plaus = BaroPlausibility()
    result = plaus.update(0.0, value)
    assert not result.usable
    assert [(v.check, str(v.dtc)) for v in result.failed] == [(check, dtc)]
    # Back in range: usable again only after the 10 s hold.
    assert not plaus.update(5.0, 0.95).usable
    assert plaus.update(10.5, 0.95).usable


def test_a_quantised_baro_that_never_changes_is_not_stuck() -> None:
    """An hour at one value (flat road, settled weather) and the MAP reference agreeing."""
    plaus = BaroPlausibility()
    t = 0.0
    for k in range(7200):
        ref = 0.953 if k % 120 == 0 else None  # a WOT or engine-off reference now and then
        result = plaus.update(t, 0.95, ref)
        assert result.usable and not result.failed
        t += PERIOD_S


def test_baro_following_the_steepest_climb_does_not_jump() -> None:
    """1.013 -> 0.75 bar in 20 min, quantised to 1 kPa, with the MAP reference."""
    plaus = BaroPlausibility()
    for k in range(2400):
        t = k * PERIOD_S
        true = 1.013 - 0.263 * t / 1200.0
        ref = true + 0.004 if k % 60 == 0 else None
        result = plaus.update(t, _quantised(true, 0.01), ref)
        assert not result.failed, (t, result.failed)


def test_a_baro_jump_is_p2230() -> None:
    plaus = BaroPlausibility()
    for k in range(20):
        plaus.update(k * PERIOD_S, 0.95)
    result = plaus.update(10.0, 0.89)
    assert [(v.check, str(v.dtc)) for v in result.failed] == [("jump", "P2230")]
    assert not result.usable


def test_baro_disagreeing_with_map_is_p2227_after_two_references() -> None:
    plaus = BaroPlausibility()
    first = plaus.update(0.0, 1.01, reference_bar=0.90)
    assert _statuses(first)["performance"] is CheckStatus.PASSED  # one is not enough
    assert _statuses(plaus.update(0.5, 1.01))["performance"] is CheckStatus.NOT_RUN
    second = plaus.update(1.0, 1.01, reference_bar=0.90)
    assert [(v.check, str(v.dtc)) for v in second.failed] == [("performance", "P2227")]
    assert not second.usable


def test_a_frozen_baro_while_the_map_reference_moves_is_stuck() -> None:
    """The car climbs 0.08 bar in 10 min; the sensor stays at its sea-level count."""
    plaus = BaroPlausibility()
    result = None
    for k in range(1301):  # the last sample has a reference
        t = k * PERIOD_S
        ref = 1.01 - 0.08 * min(t, 600.0) / 600.0 if k % 20 == 0 else None
        result = plaus.update(t, 1.01, ref)
    assert result is not None
    assert [(v.check, str(v.dtc)) for v in result.failed] == [("stuck", "P2227")]


# --- ambient temperature ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("celsius", "check", "dtc"),
    [(-45.0, "range_low", "P0073"), (65.0, "range_high", "P0072"), (math.nan, "circuit", "P0070")],
)
def test_ambient_temperature_out_of_range(celsius: float, check: str, dtc: str) -> None:
    result = AmbientTemperaturePlausibility().update(0.0, 273.15 + celsius)
    assert [(v.check, str(v.dtc)) for v in result.failed] == [(check, dtc)]
    assert not result.usable


@pytest.mark.parametrize("celsius", [-40.0, -20.0, 25.0, 45.0, 60.0])
def test_ambient_temperature_in_range_passes(celsius: float) -> None:
    result = AmbientTemperaturePlausibility().update(0.0, 273.15 + celsius)
    assert result.usable and not result.failed


def test_leaving_a_heated_garage_into_frost_is_not_a_jump() -> None:
    """A 40 K step of the air seen through a 10 s sensor, sampled every 0.5 s and quantised
    to 1 K; a loose connector's step of 15 K is a jump."""
    plaus = AmbientTemperaturePlausibility()
    for k in range(240):
        t = k * PERIOD_S
        reading = 253.15 + 40.0 * math.exp(-t / 10.0)
        result = plaus.update(t, _quantised(reading, 1.0))
        assert not result.failed, t
    result = plaus.update(120.5, 268.0)
    assert [(v.check, str(v.dtc)) for v in result.failed] == [("jump", "P0074")]


def test_cold_soak_comparison_with_the_manifold_temperature() -> None:
    soaked = 8 * 3600.0
    check = AmbientTemperaturePlausibility().update(
        0.0, 280.0, manifold_temperature_k=295.0, engine_off_s=soaked
    )
    assert [(v.check, str(v.dtc)) for v in check.failed] == [("cold_soak", "P0071")]
    agree = AmbientTemperaturePlausibility().update(
        0.0, 280.0, manifold_temperature_k=285.0, engine_off_s=soaked
    )
    assert _statuses(agree)["cold_soak"] is CheckStatus.PASSED
    short = AmbientTemperaturePlausibility().update(
        0.0, 280.0, manifold_temperature_k=300.0, engine_off_s=3600.0
    )
    assert _statuses(short)["cold_soak"] is CheckStatus.NOT_RUN and short.usable


def test_a_constant_ambient_temperature_for_hours_passes() -> None:
    plaus = AmbientTemperaturePlausibility()
    readings = np.full(7200, 291.0)
    assert all(not plaus.update(k * PERIOD_S, float(v)).failed for k, v in enumerate(readings))
