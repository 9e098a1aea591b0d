"""Firmware build of the compiled core on an emulated Cortex-M4F (QEMU mps2-an386), in one run.

    python benchmarks/firmware.py [--driver chain|kf1] [--method nearbit,paper] [--opt=-O2,-Os]
                                  [--scenario S] [--duration-s S] [--work DIR] [--json FILE]

The default is the whole real-time chain (nb_chain, firmware/driver_chain.c) in two
configurations: the ``nearbit`` method (PaperSettings.nearbit(): M8 radius 'mean', M2 'gyro',
KF1's axial fluxgate bias, KF1's angles) on the lab scenario (60 s at 200 Hz), and the ``paper``
defaults (KF3 stations and M7 on) on the field scenario (120 s at 20 Hz, the depth channel at
the connections); each at -O2 and at -Os.

1. simulates each stream (``nearbit simulate SCENARIO --out DIR --duration-s S``), reads it as
   the package reads a file (nearbit.streams.io.read_stream: time, acc, mag, gyr, md, the
   reader's flags) and writes the harness's binary input (firmware/README.md) in float32 and
   float64, the configuration block (every chain setting, the reference field, gravity, the
   accelerometer offset) in its header in the order of driver_chain.c's table;
2. builds the bare-metal harness (firmware/) with ``arm-none-eabi-gcc -mcpu=cortex-m4
   -mfpu=fpv4-sp-d16 -mfloat-abi=hard OPT -DNB_SINGLE -flto`` (TARGET_FLAGS, and at -Os the
   SIZE_FLAGS; the image is linked with LTO, the same objects once more without it for each
   file's part) with the harness's portable float libm
   (firmware/fw_math.c, the one checked bit for bit), with newlib's libm, and (chain) with
   -DFW_STAGES, nb_chain_step with its stage hooks reading SysTick (firmware/fw_stages.h); the same harness for
   the host with gcc -O2, in single precision (the same fw_math.c) and in double;
3. runs the target images on QEMU (semihosting for the files; ``-icount shift=0``, so that
   virtual time counts instructions and the SysTick read around each fw_step call gives its
   instructions, calibrated on a loop of known length);
4. checks: the QEMU rows equal the host single-precision rows bit for bit (every column, the
   status bits, NaN positions); the per-stage image's rows equal them too; the host double rows
   equal the package's compiled chain (nearbit._core._chain.Chain, or for kf1 the package's KF1)
   on the same input to 1e-9 (degrees, or relative); the instruction calibration is sane;
5. prints, per optimisation level: flash (text + rodata + data from the map file: each core
   and the cores from the link without LTO, the whole image from the LTO link), RAM (sizeof(nb_chain_state); the stack high-water mark of the
   step from painting the stack), instructions per sample (mean, 99th percentile, max; the max
   on the rows where M8 tests a window and where KF3 takes a station; per stage), and the
   float-vs-double difference of inc/azi/gtf (max, RMS; degrees) beside the method's median
   reported 1 sigma.

Exits 0 when every check passes, 1 when one fails, 2 when a tool is missing. The goals (flash
<= 32 KB, RAM <= 4 KB, < 20,000 instructions per sample on the mean) are reported against, not
enforced (``--strict-goals`` makes them checks too).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "firmware"
CORE = ROOT / "src" / "nearbit" / "_core"

ARM_CC = "arm-none-eabi-gcc"
QEMU = "qemu-system-arm"
HOST_CC = os.environ.get("CC", "gcc")
# -fno-math-errno: sqrtf is one vsqrt (no errno wrapper around it); the same bits
ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-DNB_SINGLE", "-fno-math-errno"]
# the same on both sides: no fused multiply-add (the M4F has VFMA, x86-64 by default none)
COMMON = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off", "-ffunction-sections", "-fdata-sections"]
# the core's float transcendental calls onto the harness's portable libm (firmware/fw_math.h)
FW_LIBM = ["-include", str(FW / "fw_math.h"), "-DFW_MATH_RENAME"]
# the target's image is linked with link-time optimisation (the whole program optimised at once:
# inlining and constant propagation across the files, the code for settings == NULL and other
# paths the driver never takes dropped); the objects are fat (-ffat-lto-objects: the ordinary
# code too), so that the same objects linked without LTO give the per-file breakdown.
# -fno-tree-loop-distribute-patterns: loops stay loops (not calls to newlib's memcpy, memset,
# strlen: 0.7 KB of library for a few copies)
TARGET_FLAGS = ["-flto", "-ffat-lto-objects", "-fno-tree-loop-distribute-patterns"]
# more at -Os: passes that make the code larger for no fewer instructions here (measured: -0.7
# KB, the instructions a sample the same or fewer)
SIZE_FLAGS = {"-Os": ["-fno-expensive-optimizations", "-fno-thread-jumps", "-fno-schedule-insns2", "-fno-if-conversion"]}
GOALS = {"flash_bytes": 32 * 1024, "ram_bytes": 4 * 1024, "insns_per_sample": 20000}
BUDGET_1KHZ_48MHZ = 48000  # cycles per sample at 1 kHz on a 48 MHz part

CHAIN_CORE = ["nb_chain.c", "nb_kf1.c", "nb_m8.c", "nb_m3.c", "nb_m2.c", "nb_kf2.c", "nb_kf3.c", "nb_angles.c"]
# per driver: core sources (in src/nearbit/_core), the driver file, layout of the rows
DRIVERS = {
    "kf1": {"core": ["nb_kf1.c"], "driver": "driver_kf1.c", "n_in": 12, "n_out": 9},
    "chain": {"core": CHAIN_CORE, "driver": "driver_chain.c", "n_in": 11, "n_out": 21},
}
# the chain's configurations: the method's settings, the scenario and its duration
CASES = {"nearbit": ("lab", 60.0), "paper": ("field", 120.0)}
# driver_chain.c's row: _chain.COLUMNS (18), then status, flags, events; -DFW_STAGES: the stages
N_COLS, COL_STATUS, COL_FLAGS, COL_EVENTS = 18, 18, 19, 20
EV_M8, EV_KF3 = 1, 2
STAGES = ["screen", "M8", "M3", "M2", "mag_state", "KF1", "KF1 angles", "angle sigmas", "KF2", "KF3", "M7 + row"]


class Failure(Exception):
    pass


def tools_missing() -> list:
    return [t for t in (ARM_CC, QEMU, HOST_CC, "arm-none-eabi-size") if shutil.which(t) is None]


def run(cmd, cwd=None, timeout=300):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise Failure(f"{' '.join(map(str, cmd))} -> exit {r.returncode}\n{r.stdout}{r.stderr}")
    return r


# ------------------------------------------------------------------ the streams
def simulate(scenario: str, duration_s: float, out: Path) -> Path:
    code = "import sys; from nearbit.cli.main import main; sys.exit(main(sys.argv[1:]))"
    run([sys.executable, "-c", code, "simulate", scenario, "--out", out, "--duration-s", duration_s])
    return out


def load_stream(d: Path):
    """The simulated run as the package reads it (read_stream: the reader's flags, md)."""
    from nearbit.streams.io import read_stream
    from nearbit.streams.stream import ReferenceField

    meta = json.loads((d / "run.json").read_text())
    ref = ReferenceField(**meta["reference"])
    stream, _ = read_stream(d / "sensors.csv", reference=ref)
    n = len(stream.time)
    md = np.full(n, np.nan) if stream.md is None else np.asarray(stream.md, float)
    t = np.asarray(stream.time, float)
    rate = float(meta["sample_rate_hz"])
    gap = np.zeros(n, bool)
    gap[1:] = np.diff(t) > 1.5 / rate  # samples lost before this one (KF1's driver)
    return {"t": t, "acc": np.asarray(stream.acc, float), "mag": np.asarray(stream.mag, float),
            "gyr": np.asarray(stream.gyr, float), "md": md, "gap": gap, "flags": np.asarray(stream.flags, np.uint32),
            "reference": ref, "field": ref.ned_ut(), "gravity": float(ref.gravity), "rate": rate,
            "offset": tuple(float(x) for x in meta.get("accel_offset_m", (0.0, 0.0))), "meta": meta}


def kf1_rows(s):
    n = len(s["t"])
    flags = np.column_stack([s["gap"], np.ones(n), np.zeros(n)])  # gap, mag_trusted, reopen
    cfg = np.array([*s["field"], s["gravity"]])
    return cfg, np.column_stack([s["gyr"], s["acc"], s["mag"], flags])


# driver_chain.c's C members -> the Python settings
PY_TABLE = {"m8": "magnetic", "m3": "rotation", "m2": "accel_assist", "kf1": "kf1", "kf2": "kf2", "kf3": "kf3",
            "toolface": "toolface"}
CHOICES = {"m8.method": ("lsq", "minmax", "off"), "m8.radius": ("field", "mean"),
           "m2.form": ("gyro", "rotation", "paper", "off")}
REFERENCE = ("total_ut", "dip_deg", "declination_deg", "gravity", "dip_sigma_deg")


def chain_cfg_layout() -> list:
    """(C member, kind) of the configuration block, read from driver_chain.c's table."""
    text = (FW / "driver_chain.c").read_text()
    body = text.split("static const fw_cfg_field settings[] = {", 1)[1].split("};", 1)[0]
    return re.findall(r"^\s*C\(([\w.\[\]]+),\s*(\w+)\),?\s*$", body, re.M)


def chain_cfg(settings, reference, offset, screen=True) -> np.ndarray:
    """The configuration block of a PaperSettings, a ReferenceField and the accelerometer offset
    (None: NaN; the string choices as the core's enums). Every field of the settings must be in
    driver_chain.c's table (rotation.offset_m excepted: the offset is the run's)."""
    vals, seen = [], {}
    for member, _kind in chain_cfg_layout():
        if "." in member:
            tab, name = member.split(".")
            seen.setdefault(PY_TABLE[tab], set()).add(name)
            v = getattr(getattr(settings, PY_TABLE[tab]), name)
        elif member in REFERENCE:
            v = getattr(reference, member)
        elif member.startswith("accel_offset_m["):
            v = offset[int(member[len("accel_offset_m["):-1])]
        elif member == "screen":
            v = bool(screen)
        else:
            seen.setdefault("", set()).add(member)
            v = getattr(settings, member)
        if member in CHOICES:
            v = CHOICES[member].index(v)
        vals.append(np.nan if v is None else float(v))
    tables = set(type(settings).tables())
    want = {"": {f.name for f in dataclasses.fields(settings)} - tables}
    for t in tables:
        skip = {"offset_m"} if t == "rotation" else set()
        want[t] = {f.name for f in dataclasses.fields(getattr(settings, t))} - skip
    for t, names in want.items():
        if names != seen.get(t, set()):
            raise Failure(f"driver_chain.c's settings table and PaperSettings{'.' + t if t else ''} differ: "
                          f"{sorted(names ^ seen.get(t, set()))}")
    return np.array(vals)


def chain_rows(s) -> np.ndarray:
    return np.column_stack([s["acc"], s["mag"], s["gyr"], s["md"], s["flags"].astype(float)])


def write_input(path: Path, t, rows, cfg, real) -> None:
    """NBFWIN1: magic[8], u32 real_size, n_cfg, n_in, n_rows, f64 cfg[n_cfg], then per row
    f64 t and real in[n_in] (packed, little endian)."""
    real = np.dtype(real).newbyteorder("<")
    n, n_in = rows.shape
    rec = np.dtype([("t", "<f8"), ("x", real, (n_in,))])
    body = np.empty(n, rec)
    body["t"] = t
    body["x"] = rows
    with open(path, "wb") as fh:
        fh.write(b"NBFWIN1\0")
        fh.write(np.array([real.itemsize, len(cfg), n_in, n], "<u4").tobytes())
        fh.write(np.asarray(cfg, "<f8").tobytes())
        fh.write(body.tobytes())


def read_output(path: Path):
    raw = path.read_bytes()
    if raw[:8] != b"NBFWOUT1":
        raise Failure(f"{path}: not an NBFWOUT1 file")
    size, n_out, n, _ = np.frombuffer(raw[8:24], "<u4")
    real = {4: "<f4", 8: "<f8"}[int(size)]
    out = np.frombuffer(raw[24:], real)
    if out.size != n * n_out:
        raise Failure(f"{path}: {out.size} values, expected {n} x {n_out}")
    return out.reshape(int(n), int(n_out))


#: stats.bin's values in order (firmware/main.c): the host writes the first three
STAT_KEYS = ["rows", "real_bytes", "state_bytes", "calib_insns", "calib_ticks", "ticks_total", "ticks_max",
             "row_max", "stack_at_main", "stack_io", "stack_loop", "stack_region"]


def read_stats(path: Path) -> dict:
    v = np.frombuffer(path.read_bytes(), "<u4")
    n = int(v[0])
    if n > len(STAT_KEYS) or len(v) != 1 + n:
        raise ValueError(f"{path}: not a stats.bin")
    return {k: int(x) for k, x in zip(STAT_KEYS, v[1:])}


# ------------------------------------------------------------------ builds
def build_target(work: Path, drv: dict, libm: str, opt: str, stages: bool = False) -> Path:
    b = work / f"target{opt}_{libm}{'_stages' if stages else ''}"
    b.mkdir(exist_ok=True)
    flags = [*ARM_FLAGS, opt, *TARGET_FLAGS, *SIZE_FLAGS.get(opt, [])]
    inc = ["-I", FW, "-I", CORE]
    objs = []
    core_flags = FW_LIBM if libm == "fw" else []
    for src in drv["core"]:
        o = b / (Path(src).stem + ".o")
        # -DFW_STAGES: nb_chain_step's NB_STAGE_MARK hooks read SysTick (firmware/fw_stages.h)
        marks = ["-DFW_TARGET", "-include", str(FW / "fw_stages.h")] if stages and src == "nb_chain.c" else []
        run([ARM_CC, *flags, *COMMON, "-pedantic", *core_flags, *marks, *inc, "-c", CORE / src, "-o", o])
        objs.append(o)
    harness = [drv["driver"], "main.c", "io_semihost.c", "startup_m4.c", "fw_rt.c"] + (["fw_math.c"] if libm == "fw"
                                                                                        else [])
    for src in harness:
        o = b / (Path(src).stem + ".o")
        extra = ((["-DFW_STAGES"] if stages else []) + core_flags) if src == drv["driver"] else []
        # the run-time ABI's functions are called by code generated after LTO has resolved its
        # symbols: fw_rt.c is an ordinary object
        extra += ["-fno-lto"] if src == "fw_rt.c" else []
        run([ARM_CC, *flags, *COMMON, "-DFW_TARGET", *extra, *inc, "-c", FW / src, "-o", o])
        objs.append(o)
    elf = b / "fw.elf"
    link = [ARM_CC, *flags, "-nostartfiles", "-T", FW / "mps2_an386.ld", "-Wl,--gc-sections", "--specs=nano.specs"]
    run([*link, f"-Wl,-Map={b / 'fw.map'}", *objs, "-lm", "-o", elf])
    # the same objects without LTO: what each file contributes (not run)
    run([*link, "-fno-lto", f"-Wl,-Map={b / 'fw_files.map'}", *objs, "-lm", "-o", b / "fw_files.elf"])
    return elf


def build_host(work: Path, drv: dict, single: bool) -> Path:
    b = work / ("host_single" if single else "host_double")
    b.mkdir(exist_ok=True)
    flags = ["-O2", *COMMON, "-I", FW, "-I", CORE] + (["-DNB_SINGLE"] if single else [])
    core_flags = FW_LIBM if single else []
    srcs = [(CORE / s, core_flags) for s in drv["core"]]
    srcs += [(FW / drv["driver"], core_flags)] + [(FW / s, []) for s in ("main.c", "io_host.c")]
    if single:
        srcs.append((FW / "fw_math.c", []))
    objs = []
    for src, extra in srcs:
        o = b / (src.stem + ".o")
        run([HOST_CC, *flags, *extra, "-c", src, "-o", o])
        objs.append(o)
    exe = b / "fw_host"
    run([HOST_CC, *objs, "-o", exe, "-lm"])
    return exe


# ------------------------------------------------------------------ runs
def run_host(exe: Path, input_file: Path, d: Path):
    d.mkdir(exist_ok=True)
    shutil.copy(input_file, d / "in.bin")
    run([exe], cwd=d)
    return read_output(d / "out.bin"), read_stats(d / "stats.bin")


def run_qemu(elf: Path, input_file: Path, d: Path):
    d.mkdir(exist_ok=True)
    shutil.copy(input_file, d / "in.bin")
    run([QEMU, "-M", "mps2-an386", "-cpu", "cortex-m4", "-nographic", "-monitor", "none", "-serial", "none",
         "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel", elf], cwd=d,
        timeout=900)
    steps = np.frombuffer((d / "steps.bin").read_bytes(), "<u4")
    st = read_stats(d / "stats.bin")
    ratio = st["calib_insns"] / max(st["calib_ticks"], 1)
    return read_output(d / "out.bin"), st, steps.astype(float) * ratio


# ------------------------------------------------------------------ figures
def map_sizes(map_file: Path) -> dict:
    """Bytes of the allocated sections kept in the image, per contributing file (text + rodata
    + data initialisers), from the linker map."""
    sizes: dict = {}
    text = map_file.read_text()
    body = text.split("Linker script and memory map", 1)[1]
    pat = re.compile(r"^ (\.(?:text|rodata|data|vectors|ARM\.exidx)[^\s]*)\s*\n?\s+0x([0-9a-f]+)"
                     r"\s+0x([0-9a-f]+)\s+(\S+)", re.M)
    for m in pat.finditer(body):
        size, src = int(m.group(3), 16), m.group(4)
        if size == 0:
            continue
        name = Path(src.split("(")[0]).name
        member = src.split("(")[1].rstrip(")") if "(" in src else ""
        key = name if not member else f"{name}({member})"
        sizes.setdefault(key, 0)
        sizes[key] += size
    return sizes


def group_sizes(sizes: dict, core_objs) -> dict:
    g = {"core": 0, "libm": 0, "soft-float (libgcc)": 0, "libc": 0, "harness": 0}
    for k, v in sizes.items():
        if k in core_objs:
            g["core"] += v
        elif k.startswith("libm") or k == "fw_math.o":
            g["libm"] += v
        elif k.startswith("libgcc"):
            g["soft-float (libgcc)"] += v
        elif k.startswith("libc"):
            g["libc"] += v
        else:
            g["harness"] += v
    return g


def elf_size(elf: Path) -> dict:
    out = run(["arm-none-eabi-size", "-A", elf]).stdout
    secs = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            secs[parts[0]] = int(parts[1])
    return secs


def object_size(obj: Path) -> int:
    """text (with rodata) + data of an object, arm-none-eabi-size (Berkeley)."""
    line = run(["arm-none-eabi-size", obj]).stdout.splitlines()[1].split()
    return int(line[0]) + int(line[1])


def flash_figures(elf: Path, drv: dict) -> dict:
    """The image (LTO: the program is one ltrans object in its map; the libraries' members are
    named) and, from the same objects linked without LTO, each file's part ("cores", "groups")."""
    sizes = map_sizes(elf.parent / "fw.map")
    files = map_sizes(elf.parent / "fw_files.map")
    core_objs = [Path(c).stem + ".o" for c in drv["core"]]
    groups = group_sizes(files, set(core_objs))
    lib = group_sizes({k: v for k, v in sizes.items() if k.startswith("lib")}, set())
    lib["program"] = sum(v for k, v in sizes.items() if not k.startswith("lib"))  # cores, harness, fw_math
    del lib["core"], lib["harness"]
    return {"image": sum(sizes.values()), "groups_lto": lib, "image_without_lto": sum(files.values()),
            "groups": groups, "cores": {o: files.get(o, 0) for o in core_objs},
            "core_objects": sum(object_size(elf.parent / o) for o in core_objs),
            "libm_members": {k: v for k, v in sizes.items() if k.startswith("libm")},
            "elf_sections": elf_size(elf)}


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit, NaN positions equal (a NaN's sign and payload are the FPU's: x86
    makes negative default NaNs, Arm positive ones)."""
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    na, nb = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(na, nb) and a[~na].tobytes() == b[~nb].tobytes())


def stats(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"n": 0, "mean": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"n": int(x.size), "mean": float(x.mean()), "p99": float(np.percentile(x, 99)), "max": float(x.max()),
            "argmax": int(np.argmax(x))}


def wrap180(x):
    return (x + 180.0) % 360.0 - 180.0


def kf1_angle_diffs(q_single, q_double):
    from nearbit.conventions.rotations import angles_from_quat

    ok = np.isfinite(q_single[:, 0]) & np.isfinite(q_double[:, 0])
    i1, a1, t1 = angles_from_quat(q_single[ok].astype(float))
    i2, a2, t2 = angles_from_quat(q_double[ok])
    d = {"inclination": np.degrees(i1 - i2), "azimuth": wrap180(np.degrees(a1 - a2)),
         "toolface": wrap180(np.degrees(t1 - t2))}
    return {k: (float(np.max(np.abs(v))), float(np.sqrt(np.mean(v * v)))) for k, v in d.items()}, int(ok.sum())


def chain_angle_diffs(single, double):
    """inc / azi / gtf of the float rows against the double rows (degrees; max |d|, RMS) where
    both are finite, and the method's own reported 1 sigma (median over the double rows)."""
    out = {}
    for k, col, wrap in (("inc", 0, False), ("azi", 1, True), ("gtf", 2, True)):
        a, b = single[:, col].astype(float), double[:, col]
        ok = np.isfinite(a) & np.isfinite(b)
        d = a[ok] - b[ok]
        d = wrap180(d) if wrap else d
        out[k] = (float(np.max(np.abs(d))) if d.size else float("nan"),
                  float(np.sqrt(np.mean(d * d))) if d.size else float("nan"), int(ok.sum()))
    sig = {k: float(np.nanmedian(double[:, c])) if np.isfinite(double[:, c]).any() else float("nan")
           for k, c in (("inc_sigma", 5), ("azi_sigma", 6), ("gtf_sigma", 7))}
    return out, sig


def python_reference(s):
    """The package's KF1 (its C core when built) on the same double input."""
    from nearbit.fusion.kf1 import AttitudeEKF

    ekf = AttitudeEKF(s["field"], s["gravity"])
    q, p, status, _ = ekf.batch(s["t"], s["gyr"], s["acc"], s["mag"], gap=s["gap"])
    return q, np.diagonal(p, axis1=1, axis2=2)


def chain_settings(method: str):
    from nearbit.fusion.pipeline import PaperSettings

    return PaperSettings.nearbit() if method == "nearbit" else PaperSettings()


def package_chain(s, settings):
    """The package's compiled chain (double) on the same input: (cols (n, 18), status (n,))."""
    from nearbit._core import _chain

    if _chain.SINGLE:
        raise Failure("the package's chain was built in single precision: no double reference")
    chain = _chain.Chain(settings, s["reference"], s["offset"])
    cols, status = chain.batch(s["t"], s["acc"], s["mag"], s["gyr"], s["md"], s["flags"])
    return np.asarray(cols).T, np.asarray(status)


def chain_vs_package(out_double, cols, status):
    """max over the columns of |d| / max(1, |ref|), NaN positions equal, status equal."""
    worst, nan_ok = 0.0, True
    for k in range(N_COLS):
        a, b = cols[:, k], out_double[:, k]
        if not np.array_equal(np.isnan(a), np.isnan(b)):
            nan_ok = False
            continue
        fin = np.isfinite(a)
        if fin.any():
            a_, b_ = a[fin], b[fin]
            d = np.abs(a_ - b_)
            if k in (1, 2, 3, 10, 11):  # angles: 0 and 360 are one
                d = np.abs(wrap180(a_ - b_))
            worst = max(worst, float(np.max(d / np.maximum(1.0, np.abs(a_)))))
    st_ok = np.array_equal(status.astype(np.int64), out_double[:, COL_STATUS].astype(np.int64))
    return worst, nan_ok, st_ok


# ------------------------------------------------------------------ the chain
def run_chain(a, work: Path, checks) -> dict:
    drv = DRIVERS["chain"]
    check = lambda name, ok, detail="": checks.append((name, bool(ok), detail))  # noqa: E731
    cases = {}
    for method in a.methods:
        scenario, dur = CASES[method]
        scenario = a.scenario or scenario
        dur = a.duration_s or dur
        s = load_stream(simulate(scenario, dur, work / f"stream_{method}"))
        settings = chain_settings(method)
        cfg = chain_cfg(settings, s["reference"], s["offset"])
        rows = chain_rows(s)
        write_input(work / f"in_{method}_f32.bin", s["t"], rows, cfg, np.float32)
        write_input(work / f"in_{method}_f64.bin", s["t"], rows, cfg, np.float64)
        cases[method] = {"stream": s, "settings": settings, "scenario": scenario, "duration_s": dur}

    exe1 = build_host(work, drv, True)
    exe2 = build_host(work, drv, False)
    host = {}
    for method, c in cases.items():
        s = c["stream"]
        out_h1, _ = run_host(exe1, work / f"in_{method}_f32.bin", work / f"run_host_single_{method}")
        out_h2, st_h2 = run_host(exe2, work / f"in_{method}_f64.bin", work / f"run_host_double_{method}")
        cols, status = package_chain(s, c["settings"])
        worst, nan_ok, st_ok = chain_vs_package(out_h2, cols, status)
        check(f"[{method}] host double == the package's compiled chain (all columns, status)",
              nan_ok and st_ok and worst <= 1e-9,
              f"max |d| {worst:.1e} (deg or relative), NaN positions {'equal' if nan_ok else 'DIFFER'}, "
              f"status {'equal' if st_ok else 'DIFFER'}")
        host[method] = (out_h1, out_h2, st_h2)

    fig = {"driver": "chain", "opts": {}, "cases": {}}
    for m, c in cases.items():
        s = c["stream"]
        out_h1, out_h2, st_h2 = host[m]
        ang, sig = chain_angle_diffs(out_h1, out_h2)
        status_diff = int(np.sum(out_h1[:, COL_STATUS].astype(int) != out_h2[:, COL_STATUS].astype(int)))
        fig["cases"][m] = {"scenario": c["scenario"], "duration_s": c["duration_s"], "rows": len(s["t"]),
                           "rate_hz": s["rate"], "use_kf3": bool(c["settings"].use_kf3),
                           "state_bytes_double": st_h2["state_bytes"],
                           "angles_single_vs_double_deg": ang, "median_sigma_deg": sig,
                           "status_rows_single_ne_double": status_diff,
                           "m8_window_rows": int(np.sum(out_h1[:, COL_EVENTS].astype(int) & EV_M8 != 0)),
                           "kf3_station_rows": int(np.sum(out_h1[:, COL_EVENTS].astype(int) & EV_KF3 != 0))}
    for oi, opt in enumerate(a.opts):
        elf = build_target(work, drv, "fw", opt)
        elf_st = None if a.no_stages else build_target(work, drv, "fw", opt, stages=True)
        elf_nl = None if (a.no_newlib or oi > 0) else build_target(work, drv, "newlib", opt)
        fo = {"flash": flash_figures(elf, drv), "runs": {}}
        if elf_nl is not None:
            fo["flash_newlib"] = flash_figures(elf_nl, drv)
        for m, c in cases.items():
            out_h1 = host[m][0]
            n = len(c["stream"]["t"])
            out_q, st_q, insns = run_qemu(elf, work / f"in_{m}_f32.bin", work / f"run_qemu{opt}_{m}")
            ratio = st_q["calib_insns"] / max(st_q["calib_ticks"], 1)
            check(f"[{m} {opt}] QEMU rows == host single rows (bit for bit, every column and the status)",
                  same_bits(out_q, out_h1), f"{n} rows x {out_q.shape[1]}")
            check(f"[{m} {opt}] instruction calibration (2,000,000-instruction loop)",
                  st_q["calib_ticks"] > 0 and 1 <= ratio <= 1000, f"{ratio:.3f} instructions per SysTick tick")
            aligned = int(np.sum(out_q[:, COL_STATUS].astype(int) & 16 == 0))
            check(f"[{m} {opt}] the chain aligned and ran", aligned > n // 2, f"{aligned} of {n} rows past KF1's "
                  f"warm-up")
            ev = out_q[:, COL_EVENTS].astype(int)
            r = {"insns": stats(insns), "insns_m8_window": stats(insns[ev & EV_M8 != 0]),
                 "insns_kf3_station": stats(insns[ev & EV_KF3 != 0]),
                 "insns_other": stats(insns[ev == 0]), "insns_per_tick": ratio,
                 "state_bytes": st_q["state_bytes"], "stack_step": st_q["stack_loop"] - st_q["stack_at_main"],
                 "stack_io": st_q["stack_io"] - st_q["stack_at_main"], "stack_main": st_q["stack_at_main"]}
            r["ram_bytes"] = r["state_bytes"] + r["stack_step"]
            if elf_st is not None:
                out_s, st_s, insns_s = run_qemu(elf_st, work / f"in_{m}_f32.bin", work / f"run_qemu{opt}_{m}_stages")
                check(f"[{m} {opt}] the per-stage image's rows == the plain image's (bit for bit)",
                      same_bits(np.ascontiguousarray(out_s[:, :out_q.shape[1]]), out_q))
                tk = out_s[:, out_q.shape[1]:].astype(float) * ratio
                def top(sel, k):
                    return float(tk[sel, k].max()) if sel.any() else 0.0

                r["stages"] = {name: {"mean": float(tk[:, k].mean()), "max": float(tk[:, k].max()),
                                      "on_worst_row": float(tk[int(np.argmax(insns)), k]),
                                      "max_m8_window": top(ev & EV_M8 != 0, k),
                                      "max_kf3_station": top(ev & EV_KF3 != 0, k)}
                               for k, name in enumerate(STAGES)}
                r["stages_total_mean"] = float(insns_s.mean())
                r["stack_step_stages"] = st_s["stack_loop"] - st_s["stack_at_main"]
            if elf_nl is not None:
                out_nl, st_nl, insns_nl = run_qemu(elf_nl, work / f"in_{m}_f32.bin", work / f"run_qemu{opt}_{m}_newlib")
                ang_nl, _ = chain_angle_diffs(out_nl, out_q.astype(float))
                r["newlib"] = {"insns": stats(insns_nl), "same_bits_as_fw_libm": same_bits(out_nl, out_q),
                               "angles_vs_fw_libm_deg": ang_nl,
                               "stack_step": st_nl["stack_loop"] - st_nl["stack_at_main"]}
            fo["runs"][m] = r
        fig["opts"][opt] = fo
    # goals: per optimisation level, over both configurations
    for opt, fo in fig["opts"].items():
        ram = max(r["ram_bytes"] for r in fo["runs"].values())
        mean = max(r["insns"]["mean"] for r in fo["runs"].values())
        worst = max(r["insns"]["max"] for r in fo["runs"].values())
        fo["goals"] = {"flash_bytes": (fo["flash"]["image"], fo["flash"]["image"] <= GOALS["flash_bytes"]),
                       "ram_bytes": (ram, ram <= GOALS["ram_bytes"]),
                       "insns_per_sample": (mean, mean < GOALS["insns_per_sample"]),
                       "max_fits_1khz_48mhz": (worst, worst < BUDGET_1KHZ_48MHZ)}
        if a.strict_goals:
            for k in ("flash_bytes", "ram_bytes", "insns_per_sample"):
                check(f"[{opt}] goal {k}", fo["goals"][k][1], f"{fo['goals'][k][0]:,.0f}")
    return fig


def report_chain(f: dict) -> None:
    opts = list(f["opts"])
    methods = list(f["cases"])
    kb = lambda b: f"{b:,.0f} ({b / 1024:.1f} KiB)"  # noqa: E731
    print(f"\nfirmware: the whole chain (nb_chain) on QEMU mps2-an386 (Cortex-M4F, {' '.join(ARM_FLAGS)}, "
          f"-ffp-contract=off, {' '.join(TARGET_FLAGS)}, fw_math libm"
          + "".join(f"; at {o} also {' '.join(v)}" for o, v in SIZE_FLAGS.items() if o in opts) + ")")
    for m, c in f["cases"].items():
        print(f"  {m}: settings PaperSettings{'.nearbit()' if m == 'nearbit' else '()'} (use_kf3 {c['use_kf3']}), "
              f"scenario {c['scenario']} {c['duration_s']:g} s, {c['rows']} rows at {c['rate_hz']:g} Hz; "
              f"{c['m8_window_rows']} rows where M8 tests a window, {c['kf3_station_rows']} where KF3 takes a station")
    rows = [("", [o for o in opts])]
    fl = {o: f["opts"][o]["flash"] for o in opts}
    for obj in fl[opts[0]]["cores"]:
        rows.append((f"flash, per file (linked without LTO): {obj}", [f"{fl[o]['cores'][obj]:,}" for o in opts]))
    rows.append(("  the cores", [kb(fl[o]["groups"]["core"]) for o in opts]))
    rows.append(("  libm (fw_math) / soft-float / libc",
                 [f"{fl[o]['groups']['libm']:,} / {fl[o]['groups']['soft-float (libgcc)']:,} / "
                  f"{fl[o]['groups']['libc']:,}" for o in opts]))
    rows.append(("  harness (startup, main, semihosting, run-time, driver)",
                 [f"{fl[o]['groups']['harness']:,}" for o in opts]))
    rows.append(("  the image without LTO", [kb(fl[o]["image_without_lto"]) for o in opts]))
    rows.append(("flash, the image (LTO): program / soft-float / libc / libm",
                 [f"{fl[o]['groups_lto']['program']:,} / {fl[o]['groups_lto']['soft-float (libgcc)']:,} / "
                  f"{fl[o]['groups_lto']['libc']:,} / {fl[o]['groups_lto']['libm']:,}" for o in opts]))
    rows.append(("flash: whole image, LTO (goal <= 32 KiB)",
                 [kb(fl[o]["image"]) + " " + _mark(f["opts"][o]["goals"]["flash_bytes"]) for o in opts]))
    r0 = f["opts"][opts[0]]["runs"][methods[0]]
    rows.append(("RAM: sizeof(nb_chain_state) single (double)",
                 [f"{r0['state_bytes']:,} ({f['cases'][methods[0]]['state_bytes_double']:,})" for _ in opts]))
    for m in methods:
        rows.append((f"RAM: stack of one step, {m}", [f"{f['opts'][o]['runs'][m]['stack_step']:,}" for o in opts]))
    rows.append(("RAM: state + stack (goal <= 4 KiB)",
                 [kb(f["opts"][o]["goals"]["ram_bytes"][0]) + " " + _mark(f["opts"][o]["goals"]["ram_bytes"])
                  for o in opts]))
    for m in methods:
        rows.append((f"insns/sample {m}: mean / p99 / max",
                     [f"{r['insns']['mean']:,.0f} / {r['insns']['p99']:,.0f} / {r['insns']['max']:,.0f}"
                      for r in (f["opts"][o]["runs"][m] for o in opts)]))
        rows.append((f"  {m}: max where M8 tests a window", [_max(f["opts"][o]["runs"][m]["insns_m8_window"])
                                                            for o in opts]))
        rows.append((f"  {m}: max where KF3 takes a station", [_max(f["opts"][o]["runs"][m]["insns_kf3_station"])
                                                              for o in opts]))
        rows.append((f"  {m}: max on the other rows", [_max(f["opts"][o]["runs"][m]["insns_other"]) for o in opts]))
    rows.append(("insns goal: mean < 20,000", [", ".join(f"{m} {_mark((0, r['insns']['mean'] < 20000))}"
                                                         for m, r in f["opts"][o]["runs"].items()) for o in opts]))
    rows.append(("max < 48,000 (1 kHz at 48 MHz, at 1 cycle/insn)",
                 [f"{f['opts'][o]['goals']['max_fits_1khz_48mhz'][0]:,.0f} "
                  f"({f['opts'][o]['goals']['max_fits_1khz_48mhz'][0] / BUDGET_1KHZ_48MHZ:.0%})" for o in opts]))
    if "stages" in r0:
        for m in methods:
            rows.append((f"per stage, {m}: mean / max (insns)", ["" for _ in opts]))
            for name in STAGES:
                rows.append((f"  {name}", [f"{st['mean']:,.0f} / {st['max']:,.0f}"
                                           for st in (f["opts"][o]["runs"][m]["stages"][name] for o in opts)]))
            rows.append(("  (sum of the stages' means; fw_step's mean)",
                         [f"{sum(v['mean'] for v in f['opts'][o]['runs'][m]['stages'].values()):,.0f}; "
                          f"{f['opts'][o]['runs'][m]['insns']['mean']:,.0f}" for o in opts]))
    for m in methods:
        if "newlib" in f["opts"][opts[0]]["runs"][m]:
            nl = f["opts"][opts[0]]["runs"][m]["newlib"]
            worst = max(v[0] for v in nl["angles_vs_fw_libm_deg"].values())
            rows.append((f"newlib's libm instead, {m} ({opts[0]}): flash / mean / max",
                         [f"{f['opts'][opts[0]]['flash_newlib']['image']:,} / {nl['insns']['mean']:,.0f} / "
                          f"{nl['insns']['max']:,.0f}; angles off fw_math by <= {worst:.1e} deg"] +
                         ["" for _ in opts[1:]]))
    w = max(len(k) for k, _ in rows)
    ws = [max(len(r[1][i]) for r in rows) for i in range(len(opts))]
    for k, vals in rows:
        print(f"  {k:<{w}}  " + "  ".join(f"{v:<{ws[i]}}" for i, v in enumerate(vals)))
    print("\n  float (QEMU) - double (host) of the angles, degrees, beside the method's median 1 sigma:")
    for m, c in f["cases"].items():
        a, sg = c["angles_single_vs_double_deg"], c["median_sigma_deg"]
        print(f"    {m:8s} inc max {a['inc'][0]:.1e} RMS {a['inc'][1]:.1e} | azi max {a['azi'][0]:.1e} RMS "
              f"{a['azi'][1]:.1e} | gtf max {a['gtf'][0]:.1e} RMS {a['gtf'][1]:.1e}  (median sigma inc "
              f"{sg['inc_sigma']:.3f}, azi {sg['azi_sigma']:.3f}, gtf {sg['gtf_sigma']:.3f}; status differs on "
              f"{c['status_rows_single_ne_double']} of {c['rows']} rows)")


def _max(s: dict) -> str:
    return f"{s['max']:,.0f} ({s['n']} rows)" if s["n"] else "-"


# ------------------------------------------------------------------ KF1 alone
def run_kf1(a, work: Path, checks) -> dict:
    drv = DRIVERS["kf1"]
    check = lambda name, ok, detail="": checks.append((name, bool(ok), detail))  # noqa: E731
    opt = a.opts[0]
    scenario, dur = a.scenario or "lab", a.duration_s or 60.0
    s = load_stream(simulate(scenario, dur, work / "stream"))
    cfg, rows = kf1_rows(s)
    n = len(s["t"])
    write_input(work / "in_f32.bin", s["t"], rows, cfg, np.float32)
    write_input(work / "in_f64.bin", s["t"], rows, cfg, np.float64)
    elf = build_target(work, drv, "fw", opt)
    exe1 = build_host(work, drv, True)
    exe2 = build_host(work, drv, False)
    out_q, st_q, insns = run_qemu(elf, work / "in_f32.bin", work / "run_qemu")
    out_h1, _ = run_host(exe1, work / "in_f32.bin", work / "run_host_single")
    out_h2, st_h2 = run_host(exe2, work / "in_f64.bin", work / "run_host_double")
    check("QEMU rows == host single rows (bit for bit)", same_bits(out_q, out_h1), f"{n} rows x {out_q.shape[1]}")
    q_py, _ = python_reference(s)
    have = out_h2[:, 1] == 1
    dq = float(np.max(np.abs(out_h2[have, 2:6] - q_py[have]))) if have.any() else 0.0
    check("host double == the package's KF1 (same input)",
          np.array_equal(have, np.isfinite(q_py[:, 0])) and dq <= 1e-12, f"max |dq| {dq:.1e}")
    ratio = st_q["calib_insns"] / max(st_q["calib_ticks"], 1)
    check("instruction calibration (2,000,000-instruction loop)", st_q["calib_ticks"] > 0 and 1 <= ratio <= 1000,
          f"{ratio:.3f} instructions per SysTick tick")
    status_q = out_q[:, 0].astype(int)
    check("the filter aligned and ran", have.any() and (status_q == 1).sum() > n // 2,
          f"{int((status_q == 1).sum())} of {n} rows 'ok'")
    fl = flash_figures(elf, drv)
    stack_core = st_q["stack_loop"] - st_q["stack_at_main"]
    ram = st_q["state_bytes"] + stack_core
    angles, n_ang = kf1_angle_diffs(out_q[:, 2:6], out_h2[:, 2:6])
    names = {0: "warm_up", 1: "ok", 2: "predicted", 3: "mag_disturbed", 4: "no_heading"}
    by_status = {names.get(int(c), str(c)): (int((status_q == c).sum()), float(insns[status_q == c].mean()),
                                             float(insns[status_q == c].max())) for c in np.unique(status_q)}
    fig = {"driver": "kf1", "scenario": scenario, "rows": n, "rate_hz": s["rate"], "opt": opt,
           "flash_core_object": fl["core_objects"], "flash_core_in_image": fl["groups"]["core"],
           "flash_image": fl["image"], "flash_groups": fl["groups"], "elf_sections": fl["elf_sections"],
           "state_bytes_single": st_q["state_bytes"], "state_bytes_double": st_h2["state_bytes"],
           "stack_core": stack_core, "stack_io": st_q["stack_io"] - st_q["stack_at_main"],
           "stack_harness_main": st_q["stack_at_main"], "ram_bytes": ram, "insns_per_tick": ratio,
           "insns_mean": float(insns.mean()), "insns_p99": float(np.percentile(insns, 99)),
           "insns_max": float(insns.max()), "insns_max_row": int(st_q["row_max"]), "insns_by_status": by_status,
           "angles_single_vs_double_deg": angles, "angle_rows": n_ang}
    goal_ok = {"flash_bytes": fl["image"] <= GOALS["flash_bytes"], "ram_bytes": ram <= GOALS["ram_bytes"],
               "insns_per_sample": fig["insns_mean"] < GOALS["insns_per_sample"]}
    fig["goals"] = {k: (GOALS[k], goal_ok[k]) for k in GOALS}
    if a.strict_goals:
        for k, ok in goal_ok.items():
            check(f"goal {k}", ok)
    return fig


def report_kf1(f: dict) -> None:
    kb = lambda b: f"{b:,} B ({b / 1024:.1f} KiB)"  # noqa: E731
    g = f["flash_groups"]
    print(f"\nfirmware: kf1 on QEMU mps2-an386 (Cortex-M4F, {' '.join(ARM_FLAGS)} {f['opt']} {' '.join(TARGET_FLAGS)} "
          f"{' '.join(SIZE_FLAGS.get(f['opt'], []))}), "
          f"{f['scenario']} {f['rows']} rows at {f['rate_hz']:g} Hz\n")
    rows = [
        ("flash: core object (text+rodata+data)", kb(f["flash_core_object"])),
        ("flash: core kept in the image (linked without LTO)", kb(f["flash_core_in_image"])),
        ("flash: libm (fw_math.c) / soft-float (libgcc) / libc", f"{g['libm']:,} / {g['soft-float (libgcc)']:,} / "
                                                                 f"{g['libc']:,} B"),
        ("flash: harness (startup, main, semihosting, run-time, driver)", f"{g['harness']:,} B"),
        ("flash: whole image, LTO", kb(f["flash_image"]) + f"  goal <= 32 KiB: {_mark(f['goals']['flash_bytes'])}"),
        ("RAM: state struct (single / double build)", f"{f['state_bytes_single']:,} / {f['state_bytes_double']:,} B"),
        ("RAM: stack of fw_step (high-water below main)", f"{f['stack_core']:,} B (file calls: {f['stack_io']:,} B; "
                                                          f"main's frame {f['stack_harness_main']:,} B)"),
        ("RAM: state + stack", kb(f["ram_bytes"]) + f"  goal <= 4 KiB: {_mark(f['goals']['ram_bytes'])}"),
        ("instructions per sample: mean / p99 / max",
         f"{f['insns_mean']:,.0f} / {f['insns_p99']:,.0f} / {f['insns_max']:,.0f} (row {f['insns_max_row']})"
         f"  goal < 20,000: {_mark(f['goals']['insns_per_sample'])}"),
        ("  (resolution)", f"{f['insns_per_tick']:.2f} instructions per SysTick tick"),
    ]
    for k, (cnt, mean, mx) in f["insns_by_status"].items():
        rows.append((f"  status {k}", f"{cnt} rows: mean {mean:,.0f}, max {mx:,.0f}"))
    for k, (mx, rms) in f["angles_single_vs_double_deg"].items():
        rows.append((f"float - double {k} (deg)", f"max {mx:.2e}, RMS {rms:.2e} over {f['angle_rows']} rows"))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")


def _mark(goal) -> str:
    return "met" if goal[1] else "NOT met"


# ------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--driver", default="chain", choices=sorted(DRIVERS))
    ap.add_argument("--method", default="nearbit,paper",
                    help="chain: the configurations, comma-separated (nearbit: lab 60 s; paper: field 120 s)")
    ap.add_argument("--scenario", default=None, help="the scenario for every configuration (default: per method)")
    ap.add_argument("--duration-s", type=float, default=None, help="the duration for every configuration")
    ap.add_argument("--work", type=Path, default=None, help="keep the builds and runs in this folder")
    ap.add_argument("--opt", default="-O2,-Os", help="the target's optimisation flags, comma-separated "
                                                     "(kf1: the first)")
    ap.add_argument("--no-newlib", action="store_true", help="skip the image with newlib's libm")
    ap.add_argument("--no-stages", action="store_true", help="chain: skip the per-stage image")
    ap.add_argument("--strict-goals", action="store_true", help="the goals are checks too")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    a.opts = [o.strip() for o in a.opt.split(",") if o.strip()]
    a.methods = [m.strip() for m in a.method.split(",") if m.strip()]
    bad = [m for m in a.methods if m not in CASES]
    if bad or not a.methods or not a.opts:
        ap.error(f"--method: choose from {', '.join(CASES)}; --opt: at least one flag")
    missing = tools_missing()
    if missing:
        print("firmware: missing tools: " + ", ".join(missing) + " (apt-get install gcc-arm-none-eabi "
              "libnewlib-arm-none-eabi qemu-system-arm)")
        return 2
    tmp = None
    if a.work is None:
        tmp = tempfile.TemporaryDirectory(prefix="nearbit-fw-")
        work = Path(tmp.name)
    else:
        work = a.work.resolve()
        work.mkdir(parents=True, exist_ok=True)
    checks: list = []
    try:
        fig = run_chain(a, work, checks) if a.driver == "chain" else run_kf1(a, work, checks)
        (report_chain if a.driver == "chain" else report_kf1)(fig)
        if a.json:
            a.json.write_text(json.dumps(fig, indent=1))
    except Failure as e:
        print(f"firmware: {e}")
        checks.append(("build and runs", False, str(e).splitlines()[0]))
    finally:
        if tmp is not None:
            tmp.cleanup()
    print()
    for name, ok, detail in checks:
        print(f"  [{'ok' if ok else 'FAIL'}] {name}" + (f": {detail}" if detail else ""))
    return 0 if checks and all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
