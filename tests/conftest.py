"""Test-suite setup: headless rendering and single-threaded BLAS (small matrices on a shared
2-core machine: threads only add contention), set before numpy/mujoco load their libraries."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
os.environ.pop("MLFLOW_TRACKING_URI", None)  # tests use their own stores
