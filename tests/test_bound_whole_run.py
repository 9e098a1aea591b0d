"""The whole-run bound (perfect gyro links every sample) against the per-hold bound."""
import numpy as np

from nearbit.evaluation.bound import crlb_whole_run, hold_bounds
from nearbit.sim import scenario_from_dict, simulate


def _scenario(segments, rate=50.0):
    return scenario_from_dict({
        "sample_rate_hz": rate, "seed": 4,
        "field": {"total_ut": 50.0, "dip_deg": 60.0, "declination_deg": 3.0},
        "initial": {"inclination_deg": 40.0, "azimuth_deg": 70.0},
        "sensors": {"accel": {"noise_ms2": 0.01}, "mag": {"noise_ut": 0.1}},
        "segment": segments,
    })


def test_single_steady_hold_equals_the_hold_bound():
    """One hold from the start: both bounds use the same samples and must agree."""
    sc = _scenario([{"duration_s": 20, "inclination_deg": 40.0, "azimuth_deg": 70.0, "rpm": 40,
                     "rpm_ramp_s": 0.0, "vibration_g": [1.0, 1.0, 0.5]}])
    _, tr = simulate(sc)
    (hb,) = hold_bounds(sc, tr)
    w = crlb_whole_run(sc, tr, [hb.t_end])
    np.testing.assert_allclose(w["inc_deg"][0], hb.bound["inc_deg"], rtol=1e-3)
    np.testing.assert_allclose(w["azi_deg"][0], hb.bound["azi_deg"], rtol=1e-3)


def test_later_holds_gain_from_earlier_ones_and_the_bound_never_grows():
    sc = _scenario([
        {"duration_s": 20, "inclination_deg": 40.0, "azimuth_deg": 70.0, "rpm": 40, "vibration_g": [1, 1, 1]},
        {"duration_s": 25, "ramp_s": 5, "inclination_deg": 70.0, "azimuth_deg": 200.0, "rpm": 40,
         "vibration_g": [1, 1, 1]},
    ])
    _, tr = simulate(sc)
    holds = hold_bounds(sc, tr)
    w = crlb_whole_run(sc, tr, [h.t_end for h in holds])
    # the second hold's whole-run bound is below its own-window bound
    assert w["inc_deg"][1] < 0.9 * holds[1].bound["inc_deg"]
    assert w["azi_deg"][1] < 0.9 * holds[1].bound["azi_deg"]
    times = np.linspace(1.0, 44.0, 30)
    wi = crlb_whole_run(sc, tr, times)
    # information only accumulates: the bound of the fixed rotation ε never rises; mapped to
    # the current axis it may move with the geometry, but in the steady stretches it falls
    steady = (times > 26.0)
    assert np.all(np.diff(wi["inc_deg"][steady]) <= 1e-12)
