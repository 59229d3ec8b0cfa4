"""The compiled parts of ltvmpc, built by ``pip install`` next to the package (everything else is in
pyproject.toml). They are declared here rather than in pyproject.toml because the ``_stepcall`` extension is
compiled against NumPy's C headers, whose folder only the NumPy installed in the build environment knows."""

import numpy
from setuptools import Extension, setup

setup(ext_modules=[
    # the riccati solver's generic library (stage sizes at run time): a plain C library loaded with ctypes;
    # the extension-module file name is only the way setuptools builds it
    Extension("ltvmpc.solvers._riccati_generic", ["ltvmpc/solvers/riccati_ipm.c"], extra_compile_args=["-O3", "-std=c11"],
              define_macros=[("LTVMPC_EXTENSION", "1")], libraries=["m"]),
    # the native controller step's Python side as one call (ltvmpc.native_step.StepCall): a CPython extension
    # module that reads and makes NumPy arrays through NumPy's C API, so installing needs Python's C headers
    # besides the C compiler (NumPy's come with NumPy)
    Extension("ltvmpc._stepcall", ["ltvmpc/_stepcall.c"], include_dirs=[numpy.get_include()],
              extra_compile_args=["-O2", "-std=c11"]),
])
