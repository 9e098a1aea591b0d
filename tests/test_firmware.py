"""The single-precision core and its firmware build (firmware/, benchmarks/firmware.py).

The strict single-precision compile of the core, the harness's float libm and the chain
driver's configuration layout run wherever gcc is; the end-to-end runs (build for the
Cortex-M4F, run on QEMU mps2-an386, rows bit for bit against the host single build, the host
double build against the package's compiled chain / KF1, figures) only where
arm-none-eabi-gcc and qemu-system-arm are on PATH (CI has none: they skip).
"""
from __future__ import annotations

import ctypes
import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import GCC, SINGLE, STRICT

ROOT = Path(__file__).resolve().parent.parent
CORE = ROOT / "src" / "nearbit" / "_core"
FW = ROOT / "firmware"
TOOLS = all(shutil.which(t) for t in ("arm-none-eabi-gcc", "qemu-system-arm", "arm-none-eabi-size", "gcc"))


def _script():
    spec = importlib.util.spec_from_file_location("nb_firmware_script", ROOT / "benchmarks" / "firmware.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _undefined(obj: Path) -> set:
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm")
    out = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


@pytest.mark.skipif(GCC is None, reason="no gcc on PATH")
@pytest.mark.parametrize("single", [False, True], ids=["double", "single"])
def test_kf1_core_compiles_strict(tmp_path, single):
    obj = tmp_path / "nb_kf1.o"
    r = subprocess.run([GCC, *STRICT, *(SINGLE if single else []), "-O2", "-c", str(CORE / "nb_kf1.c"), "-o",
                        str(obj)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    und = _undefined(obj)
    assert not und & {"malloc", "calloc", "realloc", "free"}
    if single:
        # float math only: the double build's sin, cos, ... are not called by the float one
        assert und <= {"sqrtf", "sinf", "cosf", "sincosf", "atan2f", "asinf", "hypotf", "copysignf", "fabsf",
                       "__stack_chk_fail"}, und


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="no arm-none-eabi-gcc on PATH")
def test_kf1_core_compiles_strict_for_the_m4f(tmp_path):
    r = subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard",
                        "-O2", *STRICT, *SINGLE, "-c", str(CORE / "nb_kf1.c"), "-o", str(tmp_path / "k.o")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_script_refuses_cleanly_without_the_toolchain(monkeypatch, capsys):
    fw = _script()
    monkeypatch.setattr(fw.shutil, "which", lambda name: None)
    assert fw.main(["--duration-s", "5"]) == 2
    assert "missing tools" in capsys.readouterr().out


@pytest.mark.skipif(GCC is None, reason="no gcc on PATH")
def test_single_build_time_and_settings_without_double_arithmetic(tmp_path):
    """nb_real.h's single build: nb_real_of_double is the cast (float)x bit for bit over the
    float's normal range, infinities and NaN (and 0 below it); time stamps become int64 ticks
    (nb_time_of) whose differences (nb_tsec) are a 0.01 s step as well as a float holds it, also
    after ten days, and a difference with an unset time is NaN."""
    src = tmp_path / "t.c"
    src.write_text(r'''
#include <stdio.h>
#include "nb_real.h"
int main(void) {
    double x;
    while (scanf("%la", &x) == 1) {
        const nb_time a = nb_time_of(x), b = nb_time_of(x + 0.01);
        printf("%a %a %a\n", (double)nb_real_of_double(x), (double)nb_tsec(nb_tsub(b, a)),
               (double)nb_tdiff(a, NB_TIME_NONE));
    }
    return 0;
}
''')
    exe = tmp_path / "t"
    r = subprocess.run([GCC, *STRICT, *SINGLE, "-O2", "-I", str(CORE), str(src), "-o", str(exe), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.uniform(0.0, 10 * 86400.0, 3000), rng.normal(0.0, 1.0, 500) * 10.0 ** rng.integers(-37, 38, 500),
                        np.array([0.0, -0.0, 1.0, 1e-40, np.inf, -np.inf, np.nan, 3.4028235677973366e38, 1.7e9])])
    out = subprocess.run([str(exe)], input="\n".join(float(v).hex() for v in x), capture_output=True, text=True,
                         check=True).stdout.split()
    got = np.array([float.fromhex(v) for v in out]).reshape(-1, 3)
    want = x.astype(np.float32).astype(np.float64)
    normal = ~(np.abs(x) < 2.0 ** -126) | (x == 0)
    nan = np.isnan(want)
    assert np.array_equal(got[normal & ~nan, 0], want[normal & ~nan]) and np.isnan(got[nan, 0]).all()
    assert (got[~normal, 0] == 0).all()
    finite = np.isfinite(x) & (np.abs(x) < 2.0 ** 34)
    step = (x[finite] + 0.01) - x[finite]  # the step the stamps hold, in double
    assert np.abs(got[finite, 1] - step).max() <= 2 * 2.0 ** -28 + 2.0 ** -30  # two ticks' rounding, a float ulp
    assert np.isnan(got[:, 2]).all()


@pytest.mark.skipif(not TOOLS, reason="needs arm-none-eabi-gcc, qemu-system-arm and gcc on PATH")
def test_firmware_on_qemu_equals_the_host_single_build(tmp_path):
    fw = _script()
    fig_file = tmp_path / "fig.json"
    rc = fw.main(["--driver", "kf1", "--duration-s", "12", "--no-newlib", "--work", str(tmp_path / "w"), "--json",
                  str(fig_file)])
    assert rc == 0  # QEMU == host single bit for bit; host double == the package's KF1; calibration
    f = json.loads(fig_file.read_text())
    assert f["rows"] == 12 * 200
    assert f["insns_per_tick"] == pytest.approx(40.0, rel=1e-3)  # SysTick at 25 MHz, 1 ns per instruction
    assert f["flash_image"] <= 32 * 1024 and f["flash_core_in_image"] > 5000
    assert f["state_bytes_single"] < f["state_bytes_double"] < 1280
    assert 0 < f["stack_core"] and f["ram_bytes"] <= 4 * 1024
    assert 1000 < f["insns_mean"] <= f["insns_max"]
    # float against double: far below the filter's own error (tenths of a degree)
    for mx, rms in f["angles_single_vs_double_deg"].values():
        assert 0 < rms <= mx < 0.2


# ------------------------------------------------------------------ the whole chain
@pytest.mark.skipif(GCC is None, reason="no gcc on PATH")
@pytest.mark.parametrize("single", [False, True], ids=["double", "single"])
def test_chain_driver_compiles_strict(tmp_path, single):
    for src in ("driver_chain.c", "main.c", "fw_math.c", "fw_rt.c"):
        r = subprocess.run([GCC, *STRICT, "-ffp-contract=off", *(["-DNB_SINGLE"] if single else []), "-O2", "-I",
                            str(FW), "-I", str(CORE), "-c", str(FW / src), "-o", str(tmp_path / "x.o")],
                           capture_output=True, text=True)
        assert r.returncode == 0, (src, r.stderr)


def test_chain_configuration_covers_the_settings():
    """driver_chain.c's table (the cfg block's order) names every PaperSettings field; the block
    fits the harness; a choice becomes the core's enum; None becomes NaN."""
    from nearbit.fusion.pipeline import PaperSettings
    from nearbit.streams.stream import ReferenceField

    fw = _script()
    layout = fw.chain_cfg_layout()
    ref = ReferenceField(50.0, 60.0, -3.0, 9.81)
    for settings in (PaperSettings(), PaperSettings.nearbit()):
        cfg = fw.chain_cfg(settings, ref, (0.01, -0.02))
        assert len(cfg) == len(layout)
        v = dict(zip((m for m, _ in layout), cfg))
        assert v["use_kf3"] == float(settings.use_kf3) and v["screen"] == 1.0
        assert v["m8.radius"] == ("field", "mean").index(settings.magnetic.radius)
        assert v["m2.form"] == ("gyro", "rotation", "paper", "off").index(settings.accel_assist.form)
        assert np.isnan(v["dip_sigma_deg"]) and np.isnan(v["kf2.accel_sigma_ms2"])
        assert (v["accel_offset_m[0]"], v["accel_offset_m[1]"], v["total_ut"]) == (0.01, -0.02, 50.0)
    header = (FW / "driver.h").read_text()
    assert len(layout) <= int(header.split("#define FW_MAX_CFG", 1)[1].split()[0])
    orig = fw.chain_cfg_layout
    try:  # a settings field the table lacks is refused, by name
        fw.chain_cfg_layout = lambda: [x for x in layout if x[0] != "kf1.align_s"]
        with pytest.raises(fw.Failure, match="align_s"):
            fw.chain_cfg(PaperSettings(), ref, (0.0, 0.0))
    finally:
        fw.chain_cfg_layout = orig


@pytest.mark.skipif(GCC is None, reason="no gcc on PATH")
def test_fw_math_against_the_host_libm(tmp_path):
    """The harness's float libm (the target and host single builds both use it) to a few ulp."""
    lib = tmp_path / "fw_math.so"
    r = subprocess.run([GCC, "-O2", "-ffp-contract=off", "-shared", "-fPIC", str(FW / "fw_math.c"), "-o", str(lib)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    so = ctypes.CDLL(str(lib))
    f1 = {n: getattr(so, "fw_" + n) for n in ("sinf", "cosf", "tanf", "expf", "logf", "asinf")}
    for f in f1.values():
        f.restype, f.argtypes = ctypes.c_float, [ctypes.c_float]
    for n in ("powf", "atan2f", "hypotf"):
        f = getattr(so, "fw_" + n)
        f.restype, f.argtypes = ctypes.c_float, [ctypes.c_float, ctypes.c_float]
    rng = np.random.default_rng(3)
    eps = float(np.finfo(np.float32).eps)

    def rel(got, want):
        return abs(got - want) / max(abs(want), 1e-30)

    for x in np.float32(rng.uniform(-80.0, 80.0, 300)):
        assert rel(f1["expf"](float(x)), np.exp(float(x))) < 4 * eps
    for x in np.float32(10.0 ** rng.uniform(-30, 30, 300)):
        want = np.log(float(x))
        assert abs(f1["logf"](float(x)) - want) < 4 * eps * max(1.0, abs(want))
    for x in np.float32(rng.uniform(-1.5, 1.5, 300)):
        assert rel(f1["tanf"](float(x)), np.tan(float(x))) < 6 * eps
    for d in np.float32(rng.uniform(1e-4, 2.0, 200)):
        for y in (3.0, 4.0, 5.0, -2.0, 0.5, 1.7):
            assert rel(so.fw_powf(float(d), y), float(d) ** y) < 8 * eps, (d, y)
    assert so.fw_powf(0.0, 3.0) == 0.0 and so.fw_powf(2.0, 0.0) == 1.0 and np.isnan(so.fw_powf(-2.0, 0.5))
    assert f1["expf"](-200.0) == 0.0 and f1["expf"](100.0) == np.inf and np.isnan(f1["logf"](-1.0))
    # fmodf is exact: the same bits as numpy's (the host libm's), signed zeros, subnormals, NaN cases
    fmodf = so.fw_fmodf
    fmodf.restype, fmodf.argtypes = ctypes.c_float, [ctypes.c_float, ctypes.c_float]
    bits = rng.integers(0, 2**32, size=(3000, 2), dtype=np.uint64).astype(np.uint32).view(np.float32)
    small = np.float32(rng.uniform(-1e4, 1e4, (1000, 2)))
    special = np.float32([0.0, -0.0, 1e-45, -1e-45, 1.0, -1.0, 6.2831855, np.inf, -np.inf, np.nan, 3.4e38])
    pairs = np.concatenate([bits, small, np.array([(a, b) for a in special for b in special], np.float32),
                            np.column_stack([small[:, 0], np.full(1000, np.float32(2 * np.pi))])])
    with np.errstate(invalid="ignore"):
        want = np.fmod(pairs[:, 0], pairs[:, 1])
    got = np.array([fmodf(float(x), float(y)) for x, y in pairs], np.float32)
    nan = np.isnan(want)
    assert np.array_equal(nan, np.isnan(got)) and got[~nan].tobytes() == want[~nan].tobytes()


@pytest.mark.skipif(GCC is None, reason="no gcc on PATH")
def test_fw_rt_int64_to_float_is_correctly_rounded(tmp_path):
    """The target harness's __aeabi_l2f (firmware/fw_rt.c), built for the host: the host's own
    int64 -> float conversion (round to nearest, ties to even) bit for bit."""
    lib = tmp_path / "fw_rt.so"
    r = subprocess.run([GCC, *STRICT, "-O2", "-shared", "-fPIC", str(FW / "fw_rt.c"), "-o", str(lib)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    l2f = ctypes.CDLL(str(lib)).__aeabi_l2f
    l2f.restype, l2f.argtypes = ctypes.c_float, [ctypes.c_int64]
    rng = np.random.default_rng(5)
    v = rng.integers(-2**63, 2**63 - 1, 4000, dtype=np.int64, endpoint=True) >> rng.integers(0, 64, 4000)
    ties = np.int64(1) << rng.integers(25, 62, 500)
    v = np.concatenate([v, ties + (ties >> 24), ties + (ties >> 24) * 3, -(ties + (ties >> 24)),
                        np.array([0, 1, -1, 2**31 - 1, -2**31, 2**31, 2**63 - 1, -2**63, 2**24 + 1], np.int64)])
    got = np.array([l2f(int(x)) for x in v], np.float32)
    assert got.tobytes() == v.astype(np.float32).tobytes()


@pytest.mark.skipif(not TOOLS, reason="needs arm-none-eabi-gcc, qemu-system-arm and gcc on PATH")
def test_chain_on_qemu_equals_the_host_single_build(tmp_path):
    """The whole chain, nearbit on lab and paper on field (KF3 stations), at -Os: QEMU rows ==
    host single rows bit for bit, the per-stage copy's too, host double == the package's Chain."""
    pytest.importorskip("nearbit._core._chain")
    fw = _script()
    fig_file = tmp_path / "fig.json"
    rc = fw.main(["--duration-s", "20", "--opt=-Os", "--no-newlib", "--work", str(tmp_path / "w"), "--json",
                  str(fig_file)])
    assert rc == 0
    f = json.loads(fig_file.read_text())
    assert set(f["cases"]) == {"nearbit", "paper"}
    assert f["cases"]["nearbit"]["rows"] == 20 * 200 and f["cases"]["paper"]["rows"] == 20 * 20
    assert f["cases"]["nearbit"]["m8_window_rows"] > 0 and f["cases"]["paper"]["kf3_station_rows"] > 0
    fo = f["opts"]["-Os"]
    assert fo["flash"]["groups"]["core"] > 20000 and set(fo["flash"]["cores"]) == {
        Path(c).stem + ".o" for c in fw.CHAIN_CORE}
    for m, r in fo["runs"].items():
        assert r["insns_per_tick"] == pytest.approx(40.0, rel=1e-3)
        assert r["state_bytes"] < f["cases"][m]["state_bytes_double"]
        assert 0 < r["insns"]["mean"] < r["insns"]["max"]
        total = sum(v["mean"] for v in r["stages"].values())
        assert total == pytest.approx(r["insns"]["mean"], rel=0.05)  # the stages add up to the step
        a = f["cases"][m]["angles_single_vs_double_deg"]
        sig = f["cases"][m]["median_sigma_deg"]
        assert a["inc"][0] < 0.01 * sig["inc_sigma"] and a["azi"][0] < 0.01 * sig["azi_sigma"]
