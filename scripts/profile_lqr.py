"""Profiling: pyinstrument profile of N iterations of algo=lqr on a task (GMM prior, 5 samples).

python scripts/profile_lqr.py TASK ITERS [prior: gmm|none] [samples]
"""
import sys
import time

import numpy as np
from omegaconf import OmegaConf
from pyinstrument import Profiler

from gpsexp.algos.lqr import LQR
from gpsexp.config import compose
from gpsexp.tasks import make_task

name, iters = sys.argv[1], int(sys.argv[2])
prior = sys.argv[3] if len(sys.argv) > 3 else "gmm"
N = int(sys.argv[4]) if len(sys.argv) > 4 else 5
cfg = OmegaConf.to_container(compose([f"task={name}", "algo=lqr", f"prior={prior}"]), resolve=True)
task = make_task(cfg["task"])
algo = LQR(task, cfg["algo"], cfg["prior"], N, np.random.default_rng(0))
prof = Profiler()
prof.start()
for i in range(iters):
    t0 = time.perf_counter()
    m = algo.iterate().metrics
    g = algo.priors[0].gmm if algo.priors[0] is not None else None
    print(f"it {i} {m[task.metric_name]:.4f} sample {m['time_sample_s']:.2f} fit {m['time_fit_s']:.2f} "
          f"opt {m['time_opt_s']:.2f}" + (f" EM its {g.n_iterations} reseeds {g.reseed_iterations} K {g.K}" if g else ""),
          flush=True)
prof.stop()
print(prof.output_text(unicode=False, color=False, show_all=False))
