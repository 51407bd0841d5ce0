"""odos services: dead-reckoning localisation for differential-drive robots over Zenoh."""

import os

# odos's numpy work is 3x3 matrices per sample and elementwise arrays offline: nothing that
# OpenBLAS's thread pool speeds up. Started at numpy's import, the pool costs every process
# 0.1-0.13 CPU-s (measured: `python -c "import numpy"` 0.25 -> 0.12 CPU-s here) and one idle
# thread per core. A user's own OPENBLAS_NUM_THREADS is kept. It only acts when odos is
# imported before numpy: services/__init__.py imports odos first for that reason.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
