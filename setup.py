"""Build of the compiled kernels; everything else about the package is in pyproject.toml."""

import numpy
from setuptools import Extension, setup

# No -ffast-math: results must be reproducible and the kernels rely on IEEE inf.
# numpy's headers: the kernels read numpy arrays through its C API (see Buffers in the source).
kernels = Extension("mdc_env._kernels", sources=["mdc_env/_kernels.c"], include_dirs=[numpy.get_include()])
setup(ext_modules=[kernels])
