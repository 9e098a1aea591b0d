"""Build of the optional compiled cores; all metadata lives in pyproject.toml.

The extension is ``optional``: without a C compiler the pure-Python package still installs
and nearbit.fusion.kf1.HAVE_CORE is False.
"""
import sys

from setuptools import Extension, setup

CORE = "src/nearbit/_core"
if sys.platform == "win32":
    cflags = ["/O2", "/fp:precise"]
else:
    # no FMA contraction: the core stays operation-for-operation with the Python reference
    cflags = ["-O3", "-ffp-contract=off"]

setup(
    ext_modules=[
        Extension(
            "nearbit._core._kf1",
            sources=[f"{CORE}/_kf1.c", f"{CORE}/nb_kf1.c"],
            depends=[f"{CORE}/nb_kf1.h"],
            include_dirs=[CORE],
            extra_compile_args=cflags,
            optional=True,
        )
    ]
)
