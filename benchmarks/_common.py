"""Shared helpers of the benchmark scripts (run them from the repository root or this folder)."""
from __future__ import annotations

import resource


def peak_rss_mb() -> float:
    """Peak resident memory of this process, MiB: VmHWM (reset by exec, unlike ru_maxrss,
    which a child inherits from its parent) where /proc has it."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def lab_scenario(duration_s: float, rate: float):
    """The shipped lab scenario, every segment (and ramp) stretched by the same factor."""
    from nearbit.sim import load_scenario

    sc = load_scenario("lab")
    scale = duration_s / sc.duration_s
    for seg in sc.segments:
        seg.duration_s *= scale
        if seg.ramp_s is not None:
            seg.ramp_s *= scale
    sc.sample_rate_hz = rate
    return sc
