"""Compile (first run) or load (later runs) every numba kernel once, in the launching process.

The kernels (``gpsexp._lqg_numba``, ``gpsexp._kl_numba``, ``gpsexp.dynamics.gmm``) use
``cache=True``: compiled code is kept on disk (``__pycache__`` next to the sources, or ``$NUMBA_CACHE_DIR``). Without a warm-up,
every seed worker of a fresh checkout compiles the same kernels at the same time (about 15 s of
CPU each, racing to write the same cache files). :func:`warm_up` runs each kernel once on tiny
arrays, through the public functions the algorithms call (``lqg.backward``, ``lqg.forward``,
``lqg.kl_divergence``, ``trajopt.kl_step``, ``GMM.fit``), so the cache is written once before any
worker starts and workers only load it. Whether this is a compile or a load is seen from numba's
``"numba:compile"`` event, which fires only when a kernel is really compiled (not for a cache hit).
"""
from __future__ import annotations

import sys
import time

__all__ = ["warm_up", "NOTE"]

NOTE = "compiling the LQG kernels (first run only, ~15 s)..."


def _exercise() -> None:
    """Call every numba kernel once (T = 4, dX = 2, dU = 1, a 2-cluster GMM on 3-d points)."""
    import numpy as np

    from gpsexp import lqg, trajopt
    from gpsexp.dynamics.gmm import GMM
    from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost

    T, dX, dU = 4, 2, 1
    n = dX + dU
    F = np.hstack([np.eye(dX), 0.1 * np.ones((dX, dU))])
    dyn = LinearGaussianDynamics(Fm=np.tile(F, (T - 1, 1, 1)), fv=np.zeros((T - 1, dX)),
                                 cov=np.tile(0.01 * np.eye(dX), (T - 1, 1, 1)),
                                 x0mu=np.ones(dX), x0cov=0.01 * np.eye(dX))
    cost = QuadraticCost(Cm=np.tile(np.eye(n), (T, 1, 1)), cv=np.zeros((T, n)), cc=np.zeros(T))
    prev = LinearGaussianController(K=np.zeros((T, dU, dX)), k=np.zeros((T, dU)),
                                    cov=np.tile(np.eye(dU), (T, 1, 1)))
    ctrl = lqg.backward(dyn, cost)                      # backward_kernel
    mu, sigma = lqg.forward(dyn, ctrl)                  # forward_kernel
    lqg.kl_divergence(ctrl, prev, mu, sigma)            # kl_kernel
    trajopt.kl_step(prev, dyn, cost, epsilon=0.5)       # neg_log_policy_kernel, feedback_kernel, original_kernel + the above
    points = np.random.default_rng(0).standard_normal((40, 3))
    GMM(rng=0, max_iterations=2).fit(points, K=2)      # _outer_upper_nb


def warm_up(log=print) -> float:
    """Compile or load every numba kernel once; returns the seconds it took.

    Calls ``log(NOTE)`` once, before compiling, only when something is really compiled (a fresh
    cache: first run, changed sources, another numba or CPU); a cache load is silent."""
    from numba.core import event

    class _FirstCompile(event.Listener):
        noted = False

        def on_start(self, ev) -> None:
            if not self.noted:
                self.noted = True
                log(NOTE)
                sys.stdout.flush()

        def on_end(self, ev) -> None:
            pass

    t0 = time.perf_counter()
    with event.install_listener("numba:compile", _FirstCompile()):
        _exercise()
    return time.perf_counter() - t0
