"""The one compiled piece of shoal (hostsim/_kernels.c, the physics' per-substep recurrences);
everything else is in pyproject.toml."""
from setuptools import Extension, setup

setup(ext_modules=[Extension("hostsim._kernels", ["hostsim/_kernels.c"],
                             # IEEE double arithmetic as numpy's: no fused multiply-add, no fast-math
                             extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"])])
