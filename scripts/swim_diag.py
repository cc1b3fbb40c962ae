"""Throwaway: drive LQR on a task directly and print per-iteration diagnostics.

python scripts/swim_diag.py TASK PRIOR SAMPLES ITERS SEED [key=value algo overrides...] [task.init.var=...]
"""
import sys, time
import numpy as np
from omegaconf import OmegaConf
from gpsexp.tasks import make_task
from gpsexp.algos.lqr import LQR

task_name, prior, N, iters, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
algo = dict(OmegaConf.load("conf/algo/lqr.yaml"))
tcfg = OmegaConf.load(f"conf/task/{task_name}.yaml")
for kv in sys.argv[6:]:
    k, v = kv.split("=", 1)
    if k.startswith("task."):
        OmegaConf.update(tcfg, k[5:], OmegaConf.create({"v": v})["v"] if False else __import__("yaml").safe_load(v))
    else:
        algo[k] = __import__("yaml").safe_load(v)
task = make_task(tcfg)
pcfg = dict(OmegaConf.load(f"conf/prior/{prior}.yaml"))
alg = LQR(task, algo, pcfg, N, np.random.default_rng(seed))
name = task.metric_name
t0 = time.time()
for i in range(iters):
    log = alg.iterate()
    m = log.metrics
    pr = ac = float("nan")
    if "J_prev" in m:
        pr, ac = m["J_prev"] - m["J_pred"], m["J_prev"] - m["J_act"]
    print(f"{i:3d} {name} {m[name]:7.3f} eval {m['eval_' + name]:7.3f} cost {m['cost']:8.2f} ev_cost {m['eval_cost']:8.2f} "
          f"pred {pr:8.2f} act {ac:8.2f} kl {m['kl']:8.2f} eps {m['epsilon']:8.2f} eta {m['eta']:9.3g} "
          f"mult {m['step_mult']:6.3f} dual {m['dual_iterations']:3.0f} conv {m['kl_converged']:.0f} "
          f"ts {m['time_sample_s']:.1f} tf {m['time_fit_s']:.1f} to {m['time_opt_s']:.1f}", flush=True)
print(f"total {time.time() - t0:.0f}s")
