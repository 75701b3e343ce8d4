"""Build of the compiled kernels; everything else about the package is in pyproject.toml."""

from setuptools import Extension, setup

# No -ffast-math: results must be reproducible and the kernels rely on IEEE inf.
setup(ext_modules=[Extension("mdc_env._kernels", sources=["mdc_env/_kernels.c"])])
