"""The single-precision core and its firmware build (firmware/, benchmarks/firmware.py).

The strict single-precision compile of the core runs wherever gcc is; the end-to-end run
(build for the Cortex-M4F, run on QEMU mps2-an386, rows bit for bit against the host single
build, figures) only where arm-none-eabi-gcc and qemu-system-arm are on PATH (CI has none).
"""
from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CORE = ROOT / "src" / "nearbit" / "_core"
GCC = shutil.which("gcc")
TOOLS = all(shutil.which(t) for t in ("arm-none-eabi-gcc", "qemu-system-arm", "arm-none-eabi-size", "gcc"))
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SINGLE = ["-DNB_SINGLE", "-Wdouble-promotion", "-Wfloat-conversion"]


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


@pytest.mark.skipif(not TOOLS, reason="needs arm-none-eabi-gcc, qemu-system-arm and gcc on PATH")
def test_firmware_on_qemu_equals_the_host_single_build(tmp_path):
    fw = _script()
    fig_file = tmp_path / "fig.json"
    rc = fw.main(["--duration-s", "12", "--no-newlib", "--work", str(tmp_path / "w"), "--json", str(fig_file)])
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
