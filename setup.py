"""The compiled part of swarm-map: `swarm._kernels` (Cython), which `swarm.kernels`
re-exports. Everything else is in pyproject.toml."""

from Cython.Build import cythonize
from setuptools import Extension, setup

setup(
    ext_modules=cythonize(
        [Extension("swarm._kernels", ["swarm/_kernels.pyx"], extra_compile_args=["-O2"])],
        compiler_directives={"language_level": "3"},
    ),
)
