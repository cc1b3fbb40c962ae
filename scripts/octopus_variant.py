"""Throwaway: algo=lqr (GMM, 5 samples) on octopus model variants.

python scripts/octopus_variant.py ITERS key=value ...   (model.<kw>=..., init.var=..., init.u0=..., T=...)
"""
import json
import sys
import time

import numpy as np
from omegaconf import OmegaConf

from gpsexp.algos.lqr import LQR
from gpsexp.tasks import make_task

iters = int(sys.argv[1])
cfg = OmegaConf.to_container(OmegaConf.load("conf/task/octopus.yaml"))
for a in sys.argv[2:]:
    k, v = a.split("=", 1)
    sec, key = k.split(".") if "." in k else (None, k)
    v = json.loads(v)
    if sec == "init" and key == "u0" and not isinstance(v, list):
        v = [v] * 18 + [0.0]
    (cfg[sec] if sec else cfg)[key] = v
task = make_task(cfg)
acfg = OmegaConf.to_container(OmegaConf.load("conf/algo/lqr.yaml"))
pcfg = OmegaConf.to_container(OmegaConf.load("conf/prior/gmm.yaml"))
algo = LQR(task, acfg, pcfg, 5, np.random.default_rng(0))
for i in range(iters):
    m = algo.iterate().metrics
    if i % 5 == 4 or i == iters - 1:
        ev = algo  # noqa
        U = None
        print(f"it {i} samples {(i + 1) * 5} metric {m['target_distance']:.4f} eval {m['eval_target_distance']:.4f} "
              f"cost {m['cost']:.1f} step_mult {m['step_mult']:.3f}", flush=True)
