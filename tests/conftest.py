"""Test-suite setup: headless rendering and single-threaded BLAS (small matrices on a shared
2-core machine: threads only add contention), set before numpy/mujoco load their libraries."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
os.environ.pop("MLFLOW_TRACKING_URI", None)  # tests use their own stores


import pytest  # noqa: E402

try:  # env vars are too late if numpy is already loaded: also cap the live BLAS pools
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None


@pytest.fixture(autouse=True, scope="session")
def _single_threaded_blas():
    """Multithreaded BLAS on these skinny GEMMs is slow and erratic on a shared machine."""
    if threadpool_limits is None:
        yield
    else:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
