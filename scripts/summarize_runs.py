"""Throwaway: per-seed summary of the latest launch of TASK/PRIOR in an MLflow store.

python scripts/summarize_runs.py TASK PRIOR [uri] [threshold]
"""
import sys

import numpy as np
from mlflow.tracking import MlflowClient

task, prior = sys.argv[1], sys.argv[2]
uri = sys.argv[3] if len(sys.argv) > 3 else "sqlite:////work/main/outputs/mlflow.db"
thr = float(sys.argv[4]) if len(sys.argv) > 4 else 0.01
c = MlflowClient(uri)
exp = c.get_experiment_by_name("gpsexp")
runs = c.search_runs([exp.experiment_id], f"tags.task = '{task}' and tags.prior = '{prior}'",
                     order_by=["start_time DESC"])
parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
pid = parents[0].info.run_id
kids = sorted([r for r in runs if r.data.tags.get("mlflow.parentRunId") == pid], key=lambda r: int(r.data.tags["seed"]))
print(f"{task} prior={prior} parent {pid}")
print("seed  final(samples) eval_final  best(samples)  best_eval  first<thr@samples  total  t_sample t_fit t_opt (s/iter)")
for r in kids:
    h = {k: np.array([m.value for m in sorted(c.get_metric_history(r.info.run_id, k), key=lambda m: m.step)])
         for k in ("samples", "target_distance", "eval_target_distance", "time_sample_s", "time_fit_s", "time_opt_s")}
    d, e, s = h["target_distance"], h["eval_target_distance"], h["samples"]
    below = np.flatnonzero(d < thr)
    first = int(s[below[0]]) if below.size else None
    print(f"{r.data.tags['seed']:>4}  {d[-1]:.4f}      {e[-1]:.4f}     {d.min():.4f} ({int(s[d.argmin()])})  {e.min():.4f}"
          f"     {first}    {int(s[-1])}   {h['time_sample_s'].mean():.2f}  {h['time_fit_s'].mean():.2f}  {h['time_opt_s'].mean():.3f}")
