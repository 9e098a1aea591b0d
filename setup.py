"""Build of the optional compiled cores; all metadata lives in pyproject.toml.

Each extension is ``optional``: without a C compiler (or with one that fails on a module) the
pure-Python package still installs, and the stages run their Python reference code.

``EXTENSIONS`` lists each binding module with the core sources it links; a module whose
binding source is not in the tree is skipped.
"""
import os
import sys

from setuptools import Extension, setup

CORE = "src/nearbit/_core"
if sys.platform == "win32":
    cflags = ["/O2", "/fp:precise"]
else:
    # no FMA contraction: the core stays operation-for-operation with the Python reference;
    # link-time optimisation inlines across the stages' files (the chain 3-8 % faster), which
    # changes no operation
    cflags = ["-O3", "-ffp-contract=off", "-std=c99", "-flto", "-fno-semantic-interposition"]

#: binding module -> core sources (nb_*.c) it links, besides the binding itself
EXTENSIONS = {
    "_kf1": ["nb_kf1.c"],
    "_m8": ["nb_m8.c"],
    "_prefilter": ["nb_m3.c", "nb_m2.c", "nb_kf2.c"],
    "_kf3": ["nb_kf3.c"],
    "_angles": ["nb_angles.c"],
    "_smoother": ["nb_smoother.c", "nb_angles.c", "nb_kf1.c", "nb_m2.c"],
    "_chain": ["nb_chain.c", "nb_kf1.c", "nb_m8.c", "nb_m3.c", "nb_m2.c", "nb_kf2.c", "nb_kf3.c", "nb_angles.c"],
}


def _extensions():
    out = []
    for name, core in EXTENSIONS.items():
        sources = [f"{CORE}/{name}.c"] + [f"{CORE}/{c}" for c in core]
        if not all(os.path.exists(s) for s in sources):
            continue
        out.append(Extension(
            f"nearbit._core.{name}",
            sources=sources,
            depends=[f"{CORE}/{c[:-2]}.h" for c in core] + [f"{CORE}/nb_real.h", f"{CORE}/nb_py.h"],
            include_dirs=[CORE],
            extra_compile_args=cflags,
            extra_link_args=["-flto", "-O3", "-ffp-contract=off"] if sys.platform != "win32" else [],
            optional=True,
        ))
    return out


setup(ext_modules=_extensions())
