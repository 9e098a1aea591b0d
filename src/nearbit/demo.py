"""``nearbit demo``: simulate the shipped scenarios, run every method, print the tables.

Each scenario's conditions (sample rate, rotation, vibration) are printed with its table, so
every accuracy figure comes with the conditions it holds for.
"""
from __future__ import annotations

from pathlib import Path

from . import api
from .evaluation.metrics import evaluate, format_table
from .sim import load_scenario, simulate

DEMO_SCENARIOS = ("lab", "interference", "field")


def conditions(sc) -> str:
    rot = sorted({s.rpm for s in sc.segments if not s.static and s.rpm > 0})
    vib = sorted({max(s.vibration_g) for s in sc.segments if not s.static})
    return (f"{sc.sample_rate_hz:g} Hz, {sc.duration_s:.0f} s, rpm {', '.join(f'{r:g}' for r in rot) or '0'}, "
            f"vibration σ {', '.join(f'{v:g}' for v in vib)} g per axis, "
            f"F {sc.total_ut:g} µT, dip {sc.dip_deg:g}°, accel offset {tuple(sc.accel.offset_m)} m")


def run_demo(out_dir: Path, full: bool = False, plots: bool = True, echo=print) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    tables = {}
    for name in DEMO_SCENARIOS:
        sc = load_scenario("field-full" if (full and name == "field") else name)
        stream, truth = simulate(sc)
        echo(f"\n== {sc.name}: {sc.description}\n   conditions: {conditions(sc)}")
        tru = truth.columns()
        for method in api.METHODS:
            result = api.process(stream, method=method, reference=stream.reference,
                                 accel_offset_m=sc.accel.offset_m)
            result.write(out_dir / f"{sc.name}-{method}.csv")
            stats = evaluate(result.columns(), tru)
            tables[(sc.name, method)] = stats
            echo(format_table(stats, f"-- method {method}, all samples"))
    echo(f"\nresults written to {out_dir}/")
    return tables
