"""Diagnostic driver: LQR on a task with overridable algo/prior/task settings; one line per iteration.

python scripts/swim_prior_diag.py TASK PRIOR SAMPLES ITERS SEED [algo.k=v] [prior.k=v] [task.k=v] [every=N]
Prints eval metric (noise-free rollout), sample metric, cost and step diagnostics.
"""
import sys, time
import numpy as np, yaml
from omegaconf import OmegaConf
from gpsexp.tasks import make_task
from gpsexp.algos.lqr import LQR


def build(task_name, prior, N, seed, overrides):
    algo = dict(OmegaConf.load("conf/algo/lqr.yaml"))
    tcfg = OmegaConf.load(f"conf/task/{task_name}.yaml")
    pcfg = dict(OmegaConf.load(f"conf/prior/{prior}.yaml"))
    for kv in overrides:
        k, v = kv.split("=", 1)
        grp, key = k.split(".", 1)
        v = yaml.safe_load(v)
        if grp == "task":
            OmegaConf.update(tcfg, key, v)
        elif grp == "algo":
            algo[key] = v
        elif grp == "prior":
            pcfg[key] = v
        else:
            raise ValueError(k)
    task = make_task(tcfg)
    return task, LQR(task, algo, pcfg, N, np.random.default_rng(seed))


if __name__ == "__main__":
    task_name, prior, N, iters, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    every = 1
    ov = []
    for a in sys.argv[6:]:
        if a.startswith("every="):
            every = int(a.split("=")[1])
        else:
            ov.append(a)
    task, alg = build(task_name, prior, N, seed, ov)
    name = task.metric_name
    t0 = time.time()
    for i in range(iters):
        m = alg.iterate().metrics
        if (i + 1) % every == 0 or i == iters - 1:
            print(f"{i:3d} n={(i+1)*N:4d} eval {m['eval_' + name]:7.3f} smp {m[name]:7.3f} cost {m['cost']:7.1f} "
                  f"pred {m.get('predicted_improvement', np.nan):7.1f} act {m.get('actual_improvement', np.nan):7.1f} "
                  f"kl {m['kl']:6.1f} eta {m['eta']:8.3g}", flush=True)
    print(f"total {time.time() - t0:.0f}s")
