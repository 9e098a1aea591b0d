"""Each peer must recover the truth of a noise-free rotating tool before its numbers mean
anything: frames, accelerometer sign, units, declination and timing all show up here."""
import numpy as np
import pytest

from nearbit.conventions.formulas import angle_diff_deg
from nearbit.sim import scenario_from_dict, simulate

peers = pytest.importorskip("nearbit.evaluation.peers")

NEEDS = {"vqf": "vqf", "vqf-tuned": "vqf", "vqf-offline": "vqf", "fusion": "imufusion",
         "madgwick": "ahrs", "mahony": "ahrs"}
#: max |error| (deg) after SETTLE_S on a noise-free stream: inc, azi, gtf, mtf. VQF's motion
#: gyro-bias estimator invents a small z bias on a steadily rotating, noise-free tool, so its
#: toolface drifts (with tauAcc = 30 s: 0.7° after 60 s at 30 rpm, 2° after 40 s at 50 rpm).
#: Fusion's toolface lags by a constant ≈ 0.0027° per rpm (its integration and feedback);
#: the others sit within a few 0.01°.
TOL = {
    "vqf": (0.05, 0.3, 0.3, 0.3),
    "vqf-tuned": (0.05, 0.4, 2.5, 2.5),
    "vqf-offline": (0.05, 0.3, 0.3, 0.3),
    "fusion": (0.02, 0.1, 0.2, 0.2),
    "madgwick": (0.1, 0.1, 0.1, 0.1),
    "mahony": (0.1, 0.2, 0.1, 0.1),
}
SETTLE_S = 15.0
CASES = [
    # inc, azi, toolface, dip, declination, rpm
    (40.0, 70.0, 30.0, 60.0, -7.0, 30.0),
    (75.0, 235.0, 200.0, -35.0, 4.0, 50.0),  # southern hemisphere, azimuth in the third quadrant
]


def _stream(inc, azi, tf, dip, dec, rpm, seconds=40.0):
    sc = scenario_from_dict({
        "name": "peer-clean", "sample_rate_hz": 100.0,
        "field": {"total_ut": 50.0, "dip_deg": dip, "declination_deg": dec},
        "initial": {"inclination_deg": inc, "azimuth_deg": azi, "toolface_deg": tf},
        "segment": [{"duration_s": seconds, "rpm": rpm, "rpm_ramp_s": 2.0}],
    })
    return simulate(sc)


@pytest.fixture(scope="module", params=range(len(CASES)))
def clean(request):
    return _stream(*CASES[request.param])


@pytest.mark.parametrize("name", peers.PEERS)
def test_peer_recovers_the_truth(name, clean):
    pytest.importorskip(NEEDS[name])
    stream, truth = clean
    res = peers.run_peer(name, stream, stream.reference)
    assert res.method == name and len(res) == len(stream)
    cols, tc = res.columns(), truth.columns()
    sel = tc["time_s"] >= SETTLE_S
    for a, tol in zip(("inc", "azi", "gtf", "mtf"), TOL[name]):
        err = np.abs(angle_diff_deg(cols[f"{a}_deg"][sel], tc[f"{a}_deg"][sel]))
        assert np.all(np.isfinite(err))
        assert err.max() < tol, f"{name} {a}: max error {err.max():.4f} deg > {tol}"


def test_timing_step_back_matters():
    """Without undoing Fusion's one-step lead the toolface is ω·ts (1.8° at 30 rpm, 100 Hz)
    ahead: the adapter's correction is what makes the tolerance above pass."""
    pytest.importorskip("imufusion")
    stream, truth = _stream(*CASES[0])
    q = peers.peer_quaternions("fusion", stream, stream.reference)
    lead = peers.quat_multiply(q, peers.quat_from_rotvec(stream.gyr * stream.sample_period_s))
    c = peers.attitude_from_peer(lead, "NED", stream.reference.declination_deg)
    _, _, gtf = peers.angles_from_dcm(c)
    sel = truth.time >= SETTLE_S
    err = angle_diff_deg(np.degrees(gtf[sel]), np.degrees(truth.gtf[sel]))
    assert np.median(err) == pytest.approx(1.8, abs=0.1)


def test_frames_are_rotations():
    for name, c in peers.FRAMES.items():
        assert np.allclose(c @ c.T, np.eye(3)) and np.linalg.det(c) == pytest.approx(1.0), name


def test_unusable_rows_get_no_angles():
    pytest.importorskip("vqf")
    stream, _ = _stream(*CASES[0], seconds=10.0)
    stream.acc[100:105] = np.nan
    res = peers.run_peer("vqf", stream)
    assert np.isnan(res.inc[100:105]).all() and np.isfinite(res.inc[105:]).all()
    assert all("nan_reading" in s for s in res.status[100:105]) and res.status[99] == "ok"


def test_unknown_peer():
    stream, _ = _stream(*CASES[0], seconds=1.0)
    with pytest.raises(ValueError, match="unknown peer"):
        peers.run_peer("kalman9000", stream)
