"""Firmware build of the compiled core on an emulated Cortex-M4F (QEMU mps2-an386), in one run.

    python benchmarks/firmware.py [--driver kf1] [--scenario lab] [--duration-s 60] [--work DIR]

1. simulates the stream (``nearbit simulate SCENARIO --out DIR --duration-s S``) and converts
   sensors.csv into the harness's binary input (firmware/README.md), in float32 and float64;
2. builds the bare-metal harness (firmware/) with
   ``arm-none-eabi-gcc -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -O2 -DNB_SINGLE``
   twice: with the harness's portable float libm (firmware/fw_math.c, the one checked bit
   for bit) and with newlib's libm; and the same harness for the host with gcc, in single
   precision (the same fw_math.c) and in double (the host's libm);
3. runs the target images on QEMU (semihosting for the files; ``-icount shift=0``, so that
   virtual time counts instructions and the SysTick read around each fw_step call gives its
   instructions, calibrated on a loop of known length);
4. checks: the QEMU rows equal the host single-precision rows bit for bit (NaN positions
   equal); the host double rows equal the Python package's KF1 (its C binding) on the same
   input; the instruction calibration is sane;
5. prints flash (text + rodata + data from the map file: the core alone and the whole image),
   RAM (the state struct; the stack high-water mark from painting the stack), instructions
   per sample (mean, 99th percentile, max), and the float-vs-double difference of the output
   angles (inclination, azimuth, gravity toolface; max and RMS over the aligned rows).

Exits 0 when every check passes, 1 when one fails, 2 when a tool is missing. The goals (for
the whole chain later: flash <= 32 KB, RAM <= 4 KB, < 20,000 instructions per sample) are
reported against, not enforced (``--strict-goals`` makes them checks too).
"""
from __future__ import annotations

import argparse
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
ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2", "-DNB_SINGLE"]
# the same on both sides: no fused multiply-add (the M4F has VFMA, x86-64 by default none)
COMMON = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off", "-ffunction-sections", "-fdata-sections"]
# the core's float transcendental calls onto the harness's portable libm (firmware/fw_math.h)
FW_LIBM = ["-include", str(FW / "fw_math.h"), "-DFW_MATH_RENAME"]
GOALS = {"flash_bytes": 32 * 1024, "ram_bytes": 4 * 1024, "insns_per_sample": 20000}

# per driver: core sources (in src/nearbit/_core), the driver file, layout of the rows
DRIVERS = {
    "kf1": {"core": ["nb_kf1.c"], "driver": "driver_kf1.c", "n_in": 12, "n_out": 9},
    # the whole compiled chain: firmware/driver_chain.c over nb_chain (written later)
    "chain": {"core": ["nb_chain.c"], "driver": "driver_chain.c", "n_in": None, "n_out": None},
}


class Failure(Exception):
    pass


def tools_missing() -> list:
    return [t for t in (ARM_CC, QEMU, HOST_CC, "arm-none-eabi-size") if shutil.which(t) is None]


def run(cmd, cwd=None, timeout=300):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise Failure(f"{' '.join(map(str, cmd))} -> exit {r.returncode}\n{r.stdout}{r.stderr}")
    return r


# ------------------------------------------------------------------ the stream
def simulate(scenario: str, duration_s: float, out: Path) -> Path:
    code = "import sys; from nearbit.cli.main import main; sys.exit(main(sys.argv[1:]))"
    run([sys.executable, "-c", code, "simulate", scenario, "--out", out, "--duration-s", duration_s])
    return out


def load_stream(d: Path):
    from nearbit.streams.stream import ReferenceField

    data = np.genfromtxt(d / "sensors.csv", delimiter=",", names=True, dtype=float)
    meta = json.loads((d / "run.json").read_text())
    ref = meta["reference"]
    field = ReferenceField(ref["total_ut"], ref["dip_deg"], ref.get("declination_deg", 0.0),
                           ref.get("gravity", 9.80665)).ned_ut()
    t = np.asarray(data["time_s"], float)
    cols = lambda p: np.column_stack([data[p + "_x"], data[p + "_y"], data[p + "_z"]]).astype(float)  # noqa: E731
    gyr, acc, mag = cols("gyr"), cols("acc"), cols("mag")
    rate = float(meta["sample_rate_hz"])
    gap = np.zeros(len(t), bool)
    gap[1:] = np.diff(t) > 1.5 / rate  # samples lost before this one
    return {"t": t, "gyr": gyr, "acc": acc, "mag": mag, "gap": gap, "field": field,
            "gravity": float(ref.get("gravity", 9.80665)), "rate": rate, "meta": meta}


def kf1_rows(s):
    n = len(s["t"])
    flags = np.column_stack([s["gap"], np.ones(n), np.zeros(n)])  # gap, mag_trusted, reopen
    cfg = np.array([*s["field"], s["gravity"]])
    return cfg, np.column_stack([s["gyr"], s["acc"], s["mag"], flags])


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


def read_stats(path: Path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        k, v = line.split(" ", 1)
        out[k] = int(v) if v.isdigit() else v
    return out


# ------------------------------------------------------------------ builds
def build_target(work: Path, drv: dict, libm: str) -> Path:
    b = work / f"target_{libm}"
    b.mkdir(exist_ok=True)
    inc = ["-I", FW, "-I", CORE]
    objs = []
    core_flags = FW_LIBM if libm == "fw" else []
    for src in drv["core"]:
        o = b / (Path(src).stem + ".o")
        run([ARM_CC, *ARM_FLAGS, *COMMON, "-pedantic", *core_flags, *inc, "-c", CORE / src, "-o", o])
        objs.append(o)
    harness = [drv["driver"], "main.c", "io_semihost.c", "startup_m4.c"] + (["fw_math.c"] if libm == "fw" else [])
    for src in harness:
        o = b / (Path(src).stem + ".o")
        run([ARM_CC, *ARM_FLAGS, *COMMON, "-DFW_TARGET", *inc, "-c", FW / src, "-o", o])
        objs.append(o)
    elf = b / "fw.elf"
    run([ARM_CC, *ARM_FLAGS, "-nostartfiles", "-T", FW / "mps2_an386.ld", "-Wl,--gc-sections",
         f"-Wl,-Map={b / 'fw.map'}", "--specs=nano.specs", *objs, "-lm", "-o", elf])
    return elf


def build_host(work: Path, drv: dict, single: bool) -> Path:
    b = work / ("host_single" if single else "host_double")
    b.mkdir(exist_ok=True)
    flags = ["-O2", *COMMON, "-I", FW, "-I", CORE] + (["-DNB_SINGLE"] if single else [])
    core_flags = FW_LIBM if single else []
    srcs = [(CORE / s, core_flags) for s in drv["core"]]
    srcs += [(FW / s, []) for s in (drv["driver"], "main.c", "io_host.c")]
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
    return read_output(d / "out.bin"), read_stats(d / "stats.txt")


def run_qemu(elf: Path, input_file: Path, d: Path):
    d.mkdir(exist_ok=True)
    shutil.copy(input_file, d / "in.bin")
    run([QEMU, "-M", "mps2-an386", "-cpu", "cortex-m4", "-nographic", "-monitor", "none", "-serial", "none",
         "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel", elf], cwd=d,
        timeout=600)
    steps = np.frombuffer((d / "steps.bin").read_bytes(), "<u4")
    return read_output(d / "out.bin"), read_stats(d / "stats.txt"), steps


# ------------------------------------------------------------------ figures
def map_sizes(map_file: Path) -> dict:
    """Bytes of the allocated sections kept in the image, per contributing file (text + rodata
    + data initialisers), from the linker map."""
    sizes: dict = {}
    text = map_file.read_text()
    body = text.split("Linker script and memory map", 1)[1]
    pat = re.compile(r"^ (\.(?:text|rodata|data|vectors|ARM\.exidx)[^\s]*)\s*\n?\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+)",
                     re.M)
    for m in pat.finditer(body):
        section, addr, size, src = m.group(1), int(m.group(2), 16), int(m.group(3), 16), m.group(4)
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


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit, NaN positions equal (a NaN's sign and payload are the FPU's: x86
    makes negative default NaNs, Arm positive ones)."""
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    na, nb = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(na, nb) and a[~na].tobytes() == b[~nb].tobytes())


def angle_diffs(q_single, q_double):
    from nearbit.conventions.rotations import angles_from_quat

    ok = np.isfinite(q_single[:, 0]) & np.isfinite(q_double[:, 0])
    i1, a1, t1 = angles_from_quat(q_single[ok].astype(float))
    i2, a2, t2 = angles_from_quat(q_double[ok])
    wrap = lambda x: (np.degrees(x) + 180.0) % 360.0 - 180.0  # noqa: E731
    d = {"inclination": np.degrees(i1 - i2), "azimuth": wrap(a1 - a2), "toolface": wrap(t1 - t2)}
    return {k: (float(np.max(np.abs(v))), float(np.sqrt(np.mean(v * v)))) for k, v in d.items()}, int(ok.sum())


def python_reference(s):
    """The package's KF1 (its C core when built) on the same double input."""
    from nearbit.fusion.kf1 import AttitudeEKF

    ekf = AttitudeEKF(s["field"], s["gravity"])
    q, p, status, _ = ekf.batch(s["t"], s["gyr"], s["acc"], s["mag"], gap=s["gap"])
    return q, np.diagonal(p, axis1=1, axis2=2)


# ------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--driver", default="kf1", choices=sorted(DRIVERS))
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--work", type=Path, default=None, help="keep the builds and runs in this folder")
    ap.add_argument("--opt", default="-O2", help="the target's optimisation flag (default -O2, as specified)")
    ap.add_argument("--no-newlib", action="store_true", help="skip the image with newlib's libm")
    ap.add_argument("--strict-goals", action="store_true", help="the goals are checks too")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    missing = tools_missing()
    if missing:
        print("firmware: missing tools: " + ", ".join(missing) + " (apt-get install gcc-arm-none-eabi "
              "libnewlib-arm-none-eabi qemu-system-arm)")
        return 2
    if a.driver != "kf1":
        print(f"firmware: driver {a.driver!r}: its stream conversion is not written yet")
        return 2
    drv = DRIVERS[a.driver]
    ARM_FLAGS[ARM_FLAGS.index("-O2")] = a.opt
    tmp = None
    if a.work is None:
        tmp = tempfile.TemporaryDirectory(prefix="nearbit-fw-")
        work = Path(tmp.name)
    else:
        work = a.work.resolve()
        work.mkdir(parents=True, exist_ok=True)
    checks = []

    def check(name, ok, detail=""):
        checks.append((name, bool(ok), detail))

    try:
        s = load_stream(simulate(a.scenario, a.duration_s, work / "stream"))
        cfg, rows = kf1_rows(s)
        n = len(s["t"])
        write_input(work / "in_f32.bin", s["t"], rows, cfg, np.float32)
        write_input(work / "in_f64.bin", s["t"], rows, cfg, np.float64)

        elf = build_target(work, drv, "fw")
        exe1 = build_host(work, drv, True)
        exe2 = build_host(work, drv, False)
        out_q, st_q, steps = run_qemu(elf, work / "in_f32.bin", work / "run_qemu")
        out_h1, _ = run_host(exe1, work / "in_f32.bin", work / "run_host_single")
        out_h2, st_h2 = run_host(exe2, work / "in_f64.bin", work / "run_host_double")
        newlib = None
        if not a.no_newlib:
            elf_nl = build_target(work, drv, "newlib")
            out_nl, st_nl, steps_nl = run_qemu(elf_nl, work / "in_f32.bin", work / "run_qemu_newlib")
            newlib = (elf_nl, out_nl, st_nl, steps_nl)

        # ---- checks
        check("QEMU rows == host single rows (bit for bit)", same_bits(out_q, out_h1),
              f"{n} rows x {out_q.shape[1]}")
        q_py, pd_py = python_reference(s)
        have = out_h2[:, 1] == 1
        dq = float(np.max(np.abs(out_h2[have, 2:6] - q_py[have]))) if have.any() else 0.0
        check("host double == the package's KF1 (same input)",
              np.array_equal(have, np.isfinite(q_py[:, 0])) and dq <= 1e-12, f"max |dq| {dq:.1e}")
        ratio = st_q["calib_insns"] / max(st_q["calib_ticks"], 1)
        check("instruction calibration (2,000,000-instruction loop)", st_q["calib_ticks"] > 0 and 1 <= ratio <= 1000,
              f"{st_q['calib_ticks']} ticks: {ratio:.3f} instructions per SysTick tick")
        status_q = out_q[:, 0].astype(int)
        check("the filter aligned and ran", have.any() and (status_q == 1).sum() > n // 2,
              f"{int((status_q == 1).sum())} of {n} rows 'ok'")

        # ---- figures
        sizes = map_sizes(elf.parent / "fw.map")
        core_objs = {Path(c).stem + ".o" for c in drv["core"]}
        groups = group_sizes(sizes, core_objs)
        image = sum(sizes.values())
        secs = elf_size(elf)
        core_obj = sum(object_size(elf.parent / o) for o in core_objs)
        insns = steps.astype(float) * ratio
        stack_core = st_q["stack_loop"] - st_q["stack_at_main"]
        stack_io = st_q["stack_io"] - st_q["stack_at_main"]
        ram = st_q["state_bytes"] + stack_core
        angles, n_ang = angle_diffs(out_q[:, 2:6], out_h2[:, 2:6])
        by_status = {}
        names = {0: "warm_up", 1: "ok", 2: "predicted", 3: "mag_disturbed", 4: "no_heading"}
        for code in np.unique(status_q):
            sel = status_q == code
            by_status[names.get(int(code), str(code))] = (int(sel.sum()), float(insns[sel].mean()),
                                                          float(insns[sel].max()))
        fig = {
            "driver": a.driver, "scenario": a.scenario, "rows": n, "rate_hz": s["rate"],
            "flash_core_object": core_obj, "flash_core_in_image": groups["core"], "flash_image": image,
            "flash_groups": groups, "elf_sections": secs,
            "state_bytes_single": st_q["state_bytes"], "state_bytes_double": st_h2["state_bytes"],
            "stack_core": stack_core, "stack_io": stack_io, "stack_harness_main": st_q["stack_at_main"],
            "ram_bytes": ram,
            "insns_per_tick": ratio, "insns_mean": float(insns.mean()), "insns_p99": float(np.percentile(insns, 99)),
            "insns_max": float(insns.max()), "insns_max_row": int(st_q["row_max"]),
            "insns_by_status": by_status,
            "angles_single_vs_double_deg": angles, "angle_rows": n_ang,
        }
        if newlib is not None:
            elf_nl, out_nl, st_nl, steps_nl = newlib
            sz = map_sizes(elf_nl.parent / "fw.map")
            ang_nl, _ = angle_diffs(out_nl[:, 2:6], out_q[:, 2:6])
            ins_nl = steps_nl.astype(float) * st_nl["calib_insns"] / max(st_nl["calib_ticks"], 1)
            fig["newlib"] = {"flash_image": sum(sz.values()), "flash_groups": group_sizes(sz, core_objs),
                             "insns_mean": float(ins_nl.mean()), "insns_max": float(ins_nl.max()),
                             "stack_core": st_nl["stack_loop"] - st_nl["stack_at_main"],
                             "angles_vs_fw_libm_deg": ang_nl,
                             "same_bits_as_fw_libm": same_bits(out_nl, out_q)}
        goal_ok = {"flash_bytes": image <= GOALS["flash_bytes"], "ram_bytes": ram <= GOALS["ram_bytes"],
                   "insns_per_sample": fig["insns_max"] < GOALS["insns_per_sample"]}
        fig["goals"] = {k: (GOALS[k], goal_ok[k]) for k in GOALS}
        if a.strict_goals:
            for k, ok in goal_ok.items():
                check(f"goal {k}", ok)
        report(fig)
        if a.json:
            a.json.write_text(json.dumps(fig, indent=1))
    except Failure as e:
        print(f"firmware: {e}")
        check("build and runs", False, str(e).splitlines()[0])
    finally:
        if tmp is not None:
            tmp.cleanup()
    print()
    for name, ok, detail in checks:
        print(f"  [{'ok' if ok else 'FAIL'}] {name}" + (f": {detail}" if detail else ""))
    return 0 if checks and all(ok for _, ok, _ in checks) else 1


def report(f: dict) -> None:
    kb = lambda b: f"{b:,} B ({b / 1024:.1f} KiB)"  # noqa: E731
    g = f["flash_groups"]
    print(f"\nfirmware: {f['driver']} on QEMU mps2-an386 (Cortex-M4F, {' '.join(ARM_FLAGS)}), "
          f"{f['scenario']} {f['rows']} rows at {f['rate_hz']:g} Hz\n")
    rows = [
        ("flash: core object (text+rodata+data)", kb(f["flash_core_object"])),
        ("flash: core kept in the image", kb(f["flash_core_in_image"])),
        ("flash: libm (fw_math.c) / soft-float (libgcc) / libc", f"{g['libm']:,} / {g['soft-float (libgcc)']:,} / "
                                                                 f"{g['libc']:,} B"),
        ("flash: harness (startup, main, semihosting, driver)", f"{g['harness']:,} B"),
        ("flash: whole image", kb(f["flash_image"]) + f"  goal <= 32 KiB: {_mark(f['goals']['flash_bytes'])}"),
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
    if "newlib" in f:
        nl = f["newlib"]
        rows.append(("newlib libm image: flash / insns mean / max",
                     f"{nl['flash_image']:,} B / {nl['insns_mean']:,.0f} / {nl['insns_max']:,.0f}"))
        worst = max(v[0] for v in nl["angles_vs_fw_libm_deg"].values())
        rows.append(("newlib libm vs fw_math angles (deg)", f"max {worst:.2e} (bit-identical: "
                                                            f"{nl['same_bits_as_fw_libm']})"))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")


def _mark(goal) -> str:
    return "met" if goal[1] else "NOT met"


if __name__ == "__main__":
    sys.exit(main())
