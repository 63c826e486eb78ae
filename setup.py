"""The compiled part of swarm-map: `swarm.core._kernels` (Cython), which `swarm.core.kernels`
re-exports. Everything else is in pyproject.toml."""

from Cython.Build import cythonize
from setuptools import Extension, setup

setup(
    ext_modules=cythonize(
        [Extension("swarm.core._kernels", ["swarm/core/_kernels.pyx"], extra_compile_args=["-O2"])],
        compiler_directives={"language_level": "3"},
    ),
)
