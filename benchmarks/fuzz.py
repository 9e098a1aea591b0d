"""The long run of the property-based tests: random damage to every input format (sensors
CSV, stations CSV, LAS, WITSML, RESULT) through the readers and the CLI, with many more
examples than the test suite's bounded run.

Each example must give either a clean result or exactly one line on stderr and exit 2, never
a traceback (tests/test_reader_fuzz.py, tests/test_survey_fuzz.py). Prints the examples run
per test, the time and the outcome; exit status 1 if any example failed (hypothesis prints
the smallest failing input).

    python benchmarks/fuzz.py [--examples N] [--seed S]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILES = ["tests/test_reader_fuzz.py", "tests/test_survey_fuzz.py"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=1500, help="examples per reader test (the CLI tests run a third or a quarter)")
    ap.add_argument("--seed", type=int, default=None, help="hypothesis seed (default: random)")
    args = ap.parse_args()
    env = dict(os.environ, NEARBIT_FUZZ_EXAMPLES=str(args.examples))
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *FILES]
    if args.seed is not None:
        cmd.append(f"--hypothesis-seed={args.seed}")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env)
    dt = time.perf_counter() - t0
    print(f"fuzz: {args.examples} examples per reader test (a third or a quarter per CLI test), "
          f"{dt:.0f} s, {'no failure' if proc.returncode == 0 else 'FAILED'}")
    return 0 if proc.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
