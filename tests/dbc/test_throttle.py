"""The one throttle flow law (dbc/throttle.py): its scalar, array and in-place forms agree."""

from __future__ import annotations

import numpy as np
import pytest

from dbc import throttle


def test_the_three_forms_of_beta2_agree_across_choked_flow_the_band_and_reverse_flow() -> None:
    ratio = np.concatenate([np.linspace(0.2, 1.02, 4001), [0.4125, 0.995, 0.9975, 1.0]])
    scalar = np.array([throttle.pressure_ratio_coefficient(float(r)) for r in ratio])
    array = throttle.pressure_ratio_coefficients(ratio)
    critical = np.full(ratio.size, throttle.CRITICAL_PRESSURE_RATIO)
    work = (np.empty(ratio.size), np.empty(ratio.size))
    in_place = throttle.root_into(ratio, critical, work) / throttle.CHOKED_ROOT
    # to rounding: each form keeps its own floating-point evaluation (numpy's power and exp
    # are not the C library's bit for bit)
    np.testing.assert_allclose(array, scalar, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(in_place, scalar, rtol=1e-12, atol=1e-15)
    assert scalar[ratio <= 0.4125].tolist() == [1.0] * int((ratio <= 0.4125).sum())
    assert scalar[ratio >= 1.0].tolist() == [0.0] * int((ratio >= 1.0).sum())
    # the chord joins the square root at the band's edge
    edge = 1.0 - throttle.LINEAR_BAND
    assert throttle.pressure_ratio_coefficient(edge + 1e-12) == pytest.approx(
        throttle.pressure_ratio_coefficient(edge), rel=1e-6
    )
    assert throttle.pressure_ratio_coefficient(throttle.CRITICAL_PRESSURE_RATIO + 1e-9) == (
        pytest.approx(1.0, abs=2e-4)
    )


def test_beta1_scalar_and_array_forms_agree() -> None:
    angle = np.linspace(0.0, 90.0, 901)
    scalar = [throttle.angle_coefficient(float(a)) for a in angle]
    np.testing.assert_allclose(throttle.angle_coefficients(angle), scalar, rtol=1e-14, atol=1e-15)
    assert throttle.angle_coefficient(90.0) == pytest.approx(1.0)
    assert throttle.angle_coefficient(0.0) == pytest.approx(0.0014)
