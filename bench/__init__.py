"""Benchmark suite of ssr-cl (see bench/README.md): ``python -m bench.gbuffer``."""

import os

# numpy's OpenBLAS threads spin after a BLAS call and steal cycles from the PoCL workers on a
# small machine; one BLAS thread is all the suite needs. Set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
