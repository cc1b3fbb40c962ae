"""Throwaway: run LQR on the swimmer and print controller/rollout statistics per iteration."""
import sys, time
import numpy as np, yaml
from omegaconf import OmegaConf
from gpsexp.tasks import make_task
from gpsexp.algos.lqr import LQR
from gpsexp.sampling import sample_controller

prior, N, iters, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
algo = dict(OmegaConf.load("conf/algo/lqr.yaml"))
tcfg = OmegaConf.load("conf/task/swimmer.yaml")
for kv in sys.argv[5:]:
    k, v = kv.split("=", 1)
    if k.startswith("task."):
        OmegaConf.update(tcfg, k[5:], yaml.safe_load(v))
    else:
        algo[k] = yaml.safe_load(v)
task = make_task(tcfg)
alg = LQR(task, algo, dict(OmegaConf.load(f"conf/prior/{prior}.yaml")), N, np.random.default_rng(seed))
for i in range(iters):
    log = alg.iterate()
    m = log.metrics
    ev = log.eval["train0"]
    X, U = ev.X[0], ev.U[0]
    c = alg.ctrl[0]
    sd = np.sqrt(np.einsum("tii->ti", c.cov)).mean(0)
    print(f"{i:3d} dist {m['distance_travelled']:6.3f} eval {m['eval_distance_travelled']:6.3f} "
          f"pred {m.get('J_prev', np.nan) - m.get('J_pred', np.nan):7.1f} act {m.get('J_prev', np.nan) - m.get('J_act', np.nan):7.1f} "
          f"mult {m['step_mult']:.3f} | eval |u| {np.abs(U).mean(0).round(1)} joint deg {np.degrees(np.abs(X[:, 3:5]).mean(0)).round(1)} "
          f"yaw_end {np.degrees(X[-1, 2]):6.1f} y_end {X[-1, 1]:5.2f} vx_mean {X[:, 5].mean():.3f} | ctrl sd {sd.round(2)} |K| {np.abs(c.K).mean():.2f}", flush=True)
