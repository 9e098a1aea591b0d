"""The Cramér-Rao bound of a steady window against closed forms derived by hand.

Derivations (δ = small rotation in n; dh = C_bnᵀ(v × δ); per unit dI, dA, dT0 the rotations
are e_I = Rz(A)e_y, e_z and the tool axis t). For isotropic noise the information in δ is
N·(a·P_z + b·P_u) per sample set, a = g²/σ_a², b = F²/σ_m², P_w = I − w wᵀ:

* accelerometer only: G = g(−sI sT, −sI cT, cI), ∂G/∂I ⊥ ∂G/∂T at every sample with
  |∂G/∂I| = g, |∂G/∂T| = g sI, and A does not enter: σ_I = σ_a/(g√N), σ_T = σ_a/(g sI √N),
  σ_A = inf, for any toolface sequence.
* accelerometer + magnetometer with dip 0 and A = 0 (u = e_N = e_x): J = diag(a, a+b, b) in
  δ, e_I = e_y, t = (sI, 0, cI) → J_II = N(a+b), J_IA = J_IT = 0, J_AA = Nb,
  J_AT = Nb·cI, J_TT = N(a sI² + b cI²), so σ_I² = 1/(N(a+b)) and
  σ_A² = 1/(Nb) + cI²/(N a sI²).
* unequal axes σ_x, σ_y, σ_z, accelerometer only, whole revolutions: the cross term
  J_IT ∝ Σ sT cT vanishes and J_II = N g²(cI²·(1/σ_x² + 1/σ_y²)/2 + sI²/σ_z²).
"""
import numpy as np
import pytest

from nearbit.conventions.rotations import dcm_from_angles, earth_field_ned
from nearbit.evaluation.bound import (
    bound_from_fisher, crlb_steady, fisher_steady, hold_bounds, hold_ratios, ratio_to_bound,
)
from nearbit.sim import scenario_from_dict, simulate

G = 9.80665
REVS = np.linspace(0.0, 360.0 * 7, 1400, endpoint=False)  # seven whole revolutions


@pytest.mark.parametrize("inc", [3.0, 30.0, 89.0, 150.0])
def test_accelerometer_only_closed_form(inc):
    rng = np.random.default_rng(int(inc))
    tf = rng.uniform(0, 360, 777)  # any toolface sequence, not only whole revolutions
    sa = 2.0 * G
    b = crlb_steady(inc, 123.0, tf, sa, np.inf, 50.0, 60.0)
    n = tf.size
    assert b["inc_deg"] == pytest.approx(np.degrees(sa / (G * np.sqrt(n))), rel=1e-9)
    assert b["tf_deg"] == pytest.approx(np.degrees(sa / (G * np.sin(np.radians(inc)) * np.sqrt(n))), rel=1e-9)
    assert b["azi_deg"] == np.inf


@pytest.mark.parametrize("inc", [10.0, 40.0, 80.0])
def test_both_sensors_dip0_north_closed_form(inc):
    sa, sm, f = 5.0, 0.1, 50.0
    n = REVS.size
    a, bb = G**2 / sa**2, f**2 / sm**2
    out = crlb_steady(inc, 0.0, REVS, sa, sm, f, 0.0)
    i = np.radians(inc)
    assert out["inc_deg"] == pytest.approx(np.degrees(np.sqrt(1 / (n * (a + bb)))), rel=1e-7)
    want_a = np.sqrt(1 / (n * bb) + np.cos(i) ** 2 / (n * a * np.sin(i) ** 2))
    assert out["azi_deg"] == pytest.approx(np.degrees(want_a), rel=1e-7)


def test_unequal_axes_whole_revolutions():
    sig = np.array([3.0, 1.0, 2.0]) * G
    inc = 35.0
    b = crlb_steady(inc, 200.0, REVS, sig, np.inf, 50.0, 60.0)
    i = np.radians(inc)
    j_ii = REVS.size * G**2 * (np.cos(i) ** 2 * 0.5 * (1 / sig[0] ** 2 + 1 / sig[1] ** 2) + np.sin(i) ** 2 / sig[2] ** 2)
    assert b["inc_deg"] == pytest.approx(np.degrees(1 / np.sqrt(j_ii)), rel=1e-9)
    # half a revolution is not a whole one: the cross term no longer vanishes
    half = np.linspace(0.0, 90.0, 500)
    b_half = crlb_steady(inc, 200.0, half, sig, np.inf, 50.0, 60.0)
    j_half = fisher_steady(np.radians(inc), np.radians(200.0), np.radians(half), sig, np.inf, 50.0, 60.0)
    assert abs(j_half[0, 2]) > 1e-3 * np.sqrt(j_half[0, 0] * j_half[2, 2])
    assert np.isfinite(b_half["inc_deg"])


def test_jacobian_matches_central_differences():
    """Fisher of the analytic sensitivities against the textbook sum over finite differences."""
    rng = np.random.default_rng(5)
    sa, sm, f, dip = np.array([4.0, 6.0, 2.0]), np.array([0.1, 0.2, 0.3]), 48.0, 62.0
    m_n = earth_field_ned(f, np.radians(dip))
    tf = rng.uniform(0, 2 * np.pi, 64)

    def h(th):
        c = dcm_from_angles(np.full(tf.shape, th[0]), np.full(tf.shape, th[1]), tf + th[2])
        return np.concatenate([np.einsum("nji,j->ni", c, [0, 0, G]), np.einsum("nji,j->ni", c, m_n)], axis=1)

    for th in (np.radians([40.0, 70.0, 0.0]), np.radians([120.0, 300.0, 1.0])):
        eps = 1e-6
        s = np.stack([(h(th + eps * e) - h(th - eps * e)) / (2 * eps) for e in np.eye(3)], axis=-1)
        w = np.concatenate([1 / sa**2, 1 / sm**2])
        j_num = np.einsum("nip,i,niq->pq", s, w, s)
        j = fisher_steady(th[0], th[1], tf + th[2], sa, sm, f, dip)
        assert np.max(np.abs(j - j_num)) < 1e-7 * np.abs(j_num).max()


def test_isotropic_information_ignores_the_rotation():
    """With equal σ per axis, J in (I, A, T0) is the same for any toolface sequence."""
    rng = np.random.default_rng(9)
    th = np.radians([55.0, 250.0])
    j1 = fisher_steady(*th, np.radians(REVS[:500]), 3.0, 0.05, 53.0, 58.0)
    j2 = fisher_steady(*th, rng.uniform(0, 2 * np.pi, 500), 3.0, 0.05, 53.0, 58.0)
    j3 = fisher_steady(*th, np.full(500, 1.234), 3.0, 0.05, 53.0, 58.0)
    assert np.allclose(j1, j2, rtol=1e-9, atol=0) and np.allclose(j1, j3, rtol=1e-9, atol=0)


def test_bound_scales_with_sqrt_n_and_sigma():
    a = crlb_steady(40.0, 60.0, REVS, 10.0, 0.05, 50.0, 60.0)
    b = crlb_steady(40.0, 60.0, np.tile(REVS, 4), 10.0, 0.05, 50.0, 60.0)
    c = crlb_steady(40.0, 60.0, REVS, 20.0, 0.10, 50.0, 60.0)
    for k in a:
        # J spans ~6 decades (F²/σ_m² vs g²/σ_a²): inversion keeps ~1e-8 relative
        assert b[k] == pytest.approx(a[k] / 2, rel=1e-6)
        assert c[k] == pytest.approx(2 * a[k], rel=1e-6)


def test_magnetometer_never_raises_the_bound():
    rng = np.random.default_rng(3)
    for _ in range(40):
        inc, azi, dip = rng.uniform(1, 179), rng.uniform(0, 360), rng.uniform(-85, 85)
        tf = rng.uniform(0, 360, 50)
        sa = rng.uniform(0.01, 30.0, 3)
        acc = crlb_steady(inc, azi, tf, sa, np.inf, 50.0, dip)
        for sm in (1e3, 1.0, 0.01):
            both = crlb_steady(inc, azi, tf, sa, sm, 50.0, dip)
            assert both["inc_deg"] <= acc["inc_deg"] * (1 + 1e-9)
            assert both["tf_deg"] <= acc["tf_deg"] * (1 + 1e-9)
            assert np.isfinite(both["azi_deg"])


def test_unknown_dip_leaves_inclination_to_the_accelerometers():
    """With the dip unknown (no prior) the magnetometer tells nothing about inclination:
    σ_I is the accelerometer-only σ_a/(g√N); a known dip can only help."""
    rng = np.random.default_rng(4)
    for _ in range(10):
        inc, azi, dip = rng.uniform(5, 175), rng.uniform(0, 360), rng.uniform(-80, 80)
        tf = rng.uniform(0, 360, 300)
        free = crlb_steady(inc, azi, tf, 10.0, 0.05, 50.0, dip, dip_sigma_deg=np.inf)
        assert free["inc_deg"] == pytest.approx(np.degrees(10.0 / (G * np.sqrt(300))), rel=1e-6)
        prior = crlb_steady(inc, azi, tf, 10.0, 0.05, 50.0, dip, dip_sigma_deg=0.3)
        known = crlb_steady(inc, azi, tf, 10.0, 0.05, 50.0, dip)
        for k in ("inc_deg", "azi_deg", "tf_deg"):
            assert known[k] <= prior[k] * (1 + 1e-9) <= free[k] * (1 + 1e-9)


def test_vertical_tool_is_degenerate():
    b = crlb_steady(0.0, 70.0, REVS, 10.0, 0.05, 50.0, 60.0)
    assert b["azi_deg"] == np.inf and b["tf_deg"] == np.inf
    assert np.isfinite(b["inc_deg"]) and b["inc_deg"] > 0
    assert bound_from_fisher(np.zeros((3, 3))).tolist() == [np.inf] * 3


def test_declination_does_not_change_the_bound():
    a = crlb_steady(40.0, 60.0, REVS, 10.0, 0.05, 50.0, 60.0)
    b = crlb_steady(40.0, 67.5, REVS, 10.0, 0.05, 50.0, 60.0, declination_deg=7.5)
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-9)


def _hold_scenario(**seg2):
    return scenario_from_dict({
        "name": "bound-holds", "sample_rate_hz": 50.0, "seed": 1,
        "field": {"total_ut": 50.0, "dip_deg": 60.0},
        "initial": {"inclination_deg": 30.0, "azimuth_deg": 80.0},
        "sensors": {"accel": {"noise_ms2": 0.01}, "mag": {"noise_ut": 0.05}},
        "segment": [
            {"duration_s": 20, "rpm": 30, "vibration_g": [1.0, 1.0, 1.0], "label": "a"},
            {"duration_s": 25, "ramp_s": 5, "inclination_deg": 40.0, "azimuth_deg": 100.0,
             "rpm": 30, "vibration_g": [2.0, 1.0, 0.5], "label": "b", **seg2},
        ],
    })


def test_hold_bounds_windows_and_sigmas():
    sc = _hold_scenario()
    _, truth = simulate(sc)
    holds = hold_bounds(sc, truth)
    assert [h.label for h in holds] == ["a", "b"]
    a, b = holds
    assert a.n == 1000 and a.t_start == 0.0 and a.t_end == pytest.approx(19.98)
    assert b.n == 1000 and b.t_start == pytest.approx(25.0) and b.t_end == pytest.approx(44.98)
    assert b.inc_deg == pytest.approx(40.0, abs=1e-9) and b.azi_deg == pytest.approx(100.0, abs=1e-9)
    want = np.sqrt((np.array([2.0, 1.0, 0.5]) * G) ** 2 + 0.01**2)
    assert np.allclose(b.sigma_acc_ms2, want, rtol=1e-12)
    direct = crlb_steady(40.0, 100.0, np.degrees(truth.gtf[b.rows]), want, 0.05, 50.0, 60.0)
    assert b.bound["inc_deg"] == pytest.approx(direct["inc_deg"], rel=1e-6)
    assert b.white and b.unmodelled == ()
    sc = _hold_scenario(vibration_band_hz=[5.0, 20.0], wobble_deg=0.2)
    _, truth = simulate(sc)
    coloured = hold_bounds(sc, truth)[1]
    assert not coloured.white and set(coloured.unmodelled) == {"band-limited vibration", "wobble"}


def test_ratio_to_bound():
    assert ratio_to_bound([3.0, -4.0], 2.5) == pytest.approx(np.sqrt(12.5) / 2.5)
    r = ratio_to_bound(np.array([[1.0, 1.0], [2.0, np.nan]]), np.array([1.0, 4.0]))
    assert np.allclose(r, [1.0, 0.5])


def test_averaging_the_data_reaches_the_bound():
    """An efficient estimator on the bound's own model sits at ratio ≈ 1: with accelerometers
    only and isotropic noise, averaging G rotated back by the known toolface gives the MLE of I.
    Monte-Carlo of 400 windows: the RMS ratio is within 10 % of 1."""
    rng = np.random.default_rng(12)
    inc, sa, n = np.radians(50.0), 9.0, 400
    tf = np.radians(REVS[:n])
    c = dcm_from_angles(np.full(n, inc), np.zeros(n), tf)
    g_b = np.einsum("nji,j->ni", c, [0.0, 0.0, G])
    errs = []
    for _ in range(400):
        meas = g_b + sa * rng.standard_normal(g_b.shape)
        g_n = np.einsum("nij,nj->i", c, meas) / n  # back to n with the known attitude sequence
        # the attitude is known up to I; rotate with T0 = 0 and A = 0: I from the n-frame mean
        i_hat = np.arctan2(-g_n[0], g_n[2]) + inc  # tilt of the averaged gravity in the N-D plane
        errs.append(np.degrees(i_hat - inc))
    bound = crlb_steady(50.0, 0.0, np.degrees(tf), sa, np.inf, 50.0, 60.0)["inc_deg"]
    assert ratio_to_bound(np.array(errs), bound) == pytest.approx(1.0, abs=0.1)


def test_hold_ratios_on_truth_and_offset():
    sc = _hold_scenario()
    _, truth = simulate(sc)
    holds = hold_bounds(sc, truth)
    cols = truth.columns()
    res = {"time_s": cols["time_s"], "inc_deg": cols["inc_deg"] + 0.5, "azi_deg": cols["azi_deg"] - 1.0}
    rows = hold_ratios(res, truth, holds, end_s=2.0)
    for h, r in zip(holds, rows):
        assert r["inc_rms"] == pytest.approx(0.5) and r["azi_rms"] == pytest.approx(1.0)
        assert r["inc_ratio"] == pytest.approx(0.5 / h.bound["inc_deg"])
