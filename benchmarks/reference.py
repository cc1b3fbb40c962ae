"""The public reference's own KL step, timed beside ours on the same problem (benchmarks only).

The reference (github.com/cbfinn/gps, python/gps) is not part of this project: point
``GPS_REFERENCE`` (or ``--reference``) at a checkout's ``python`` folder and the benchmarks import
its unmodified ``TrajOptLQRPython`` (only ``cPickle`` and the protobuf module ``gps.proto.gps_pb2``,
which its imports name but the KL step never uses, are stubbed in ``sys.modules``). Its
``update`` runs on a minimal stand-in of its algorithm object: the traj_info and controller of
the problem, its ``AlgorithmTrajOpt.compute_costs`` (the KL-augmented cost), ``base_kl_step``.

``reference_update(path)(prev, dyn, cost, epsilon, eta)`` -> a function that runs one reference
update and returns (its controller's K, k, cov, its eta, its backward passes).
"""
from __future__ import annotations

import importlib
import os
import sys
import types

import numpy as np

__all__ = ["reference_path", "reference_update"]


def reference_path(argv: list[str] | None = None) -> str | None:
    """The reference's ``python`` folder from ``--reference DIR`` or $GPS_REFERENCE, if it exists."""
    argv = sys.argv if argv is None else argv
    path = os.environ.get("GPS_REFERENCE")
    if "--reference" in argv:
        i = argv.index("--reference")
        path = argv[i + 1] if i + 1 < len(argv) else path
    if path and os.path.isdir(os.path.join(path, "gps", "algorithm")):
        return path
    return None


def _import(path: str):
    if path not in sys.path:
        sys.path.insert(0, path)
    sys.modules.setdefault("cPickle", importlib.import_module("pickle"))
    if "gps.proto.gps_pb2" not in sys.modules:
        proto = types.ModuleType("gps.proto.gps_pb2")
        for name in ("ACTION", "JOINT_ANGLES", "JOINT_VELOCITIES", "END_EFFECTOR_POINTS",
                     "END_EFFECTOR_POINT_VELOCITIES", "END_EFFECTOR_POINT_JACOBIANS", "RGB_IMAGE",
                     "RGB_IMAGE_SIZE", "IMAGE_FEAT", "NOISE", "TRIAL_ARM", "AUXILIARY_ARM"):
            setattr(proto, name, len(vars(proto)))
        sys.modules["gps.proto.gps_pb2"] = proto
    tolp = importlib.import_module("gps.algorithm.traj_opt.traj_opt_lqr_python")
    alg = importlib.import_module("gps.algorithm.algorithm_traj_opt")
    pol = importlib.import_module("gps.algorithm.policy.lin_gauss_policy")
    return tolp.TrajOptLQRPython, alg.AlgorithmTrajOpt, pol.LinearGaussianPolicy


def reference_update(path: str):
    """A function (prev, dyn, cost, epsilon, eta) -> (K, k, cov, eta, passes) running the
    reference's ``TrajOptLQRPython.update`` once (module docstring)."""
    TrajOpt, AlgorithmTrajOpt, Policy = _import(path)

    class Stand(AlgorithmTrajOpt):  # the reference's compute_costs on a minimal algorithm object
        def __init__(self, T, cur, base_kl_step):
            self.T, self.cur, self.base_kl_step = T, [cur], base_kl_step
            self._hyperparams = {"max_ent_traj": 0.0}

    def run(prev, dyn, cost, epsilon: float, eta: float = 1.0):
        T, dU, dX = prev.K.shape
        n = dX + dU
        Fm = np.zeros((T, dX, n))
        fv = np.zeros((T, dX))
        cov = np.zeros((T, dX, dX))
        Fm[:-1], fv[:-1], cov[:-1] = dyn.Fm, dyn.fv, dyn.cov
        info = types.SimpleNamespace(dynamics=types.SimpleNamespace(Fm=Fm, fv=fv, dyn_covar=cov),
                                     x0mu=dyn.x0mu.copy(), x0sigma=dyn.x0cov.copy(), cc=cost.cc.copy(),
                                     cv=cost.cv.copy(), Cm=cost.Cm.copy())
        chol = np.linalg.cholesky(prev.cov).transpose(0, 2, 1)  # the reference keeps upper factors
        distr = Policy(prev.K.copy(), prev.k.copy(), prev.cov.copy(), chol, np.linalg.inv(prev.cov))
        cur = types.SimpleNamespace(eta=eta, step_mult=1.0, traj_info=info, traj_distr=distr)
        algo = Stand(T, cur, epsilon / T)
        opt = TrajOpt({})
        calls = [0]
        backward = opt.backward

        def counted(*a, **k):
            calls[0] += 1
            return backward(*a, **k)

        opt.backward = counted
        new, new_eta = opt.update(0, algo)
        return new.K, new.k, new.pol_covar, float(new_eta), calls[0]

    return run
