"""Mutation check: do the tests catch wrong answers in the algorithm layer?

Each mutant is one deliberate bug (a sign, a transposition, a dropped term, a swapped order, a
wrong weight power, a forgotten normalization), given as an exact text replacement in one module.
The check copies the tree once (the files git tracks, as they are in the working tree), then for
each mutant applies it to the copy, runs only the test files that cover that module, restores the
file and records whether the tests failed (killed) or passed (survived).

    python benchmarks/mutants.py [--only ID ...] [--list] [--timeout 900] [-k PYTEST_EXPRESSION]

Prints one row per mutant: id, module, tests run, killed or survived, seconds; exits 1 if any
mutant survived. A mutant whose text is not found (the code moved) is reported as "stale", so the
list is kept honest as the code changes.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    id: str
    path: str          # the module, relative to the repository
    old: str | tuple   # exact text, must occur once (a tuple: several edits of the same file)
    new: str | tuple
    tests: tuple       # test files (relative) that cover the module
    what: str


M = Mutant
MUTANTS = [
    # -- the survivors found by hand (issue list) ------------------------------------------------
    M("weights-ignored", "gpsexp/algos/episodic.py",
      "obs, U, q = obs[keep], U[keep], w[keep] / w[keep].sum()",
      "obs, U, q = obs[keep], U[keep], np.full(int(keep.sum()), 1.0 / keep.sum())",
      ("tests/test_algo_baselines.py",), "fit_policy_weighted ignores its weights"),
    M("weight-power", "gpsexp/algos/episodic.py", "sq = np.sqrt(q)[:, None]", "sq = q[:, None]",
      ("tests/test_algo_baselines.py",), "weighted_controller_fit weights its rows by q, not sqrt(q)"),
    M("mdgps-old-targets", "gpsexp/algos/mdgps.py",
      "info = self.train_policy(batches, [r.ctrl for r in results], first=False)  # S-step: the new p_i",
      "info = self.train_policy(batches, [lt.prev.ctrl for lt in self.trajs], first=False)  # S-step: the new p_i",
      ("tests/test_algo_gps.py", "tests/test_on_policy.py"), "MDGPS fits the policy to the old controllers"),
    M("mdgps-adapt-anchor", "gpsexp/algos/mdgps.py",
      "diags = self.adapt(models, lins)  # the policy linearizations are the anchors",
      "diags = self.adapt(models)  # the policy linearizations are the anchors",
      ("tests/test_algo_gps.py", "tests/test_on_policy.py"), "MDGPS's step rule measures the controller, not the policy"),
    M("adapt-no-policy-term", "gpsexp/algos/local.py",
      "J_prev = trajectory_objective(prev.ctrl, prev.dyn, prev.cost, prev.policy)\n"
      "            J_act = trajectory_objective(self.ctrl if current is None else current, dyn, cost, prev.policy)",
      "J_prev = trajectory_objective(prev.ctrl, prev.dyn, prev.cost, None)\n"
      "            J_act = trajectory_objective(self.ctrl if current is None else current, dyn, cost, None)",
      ("tests/test_algo_gps.py", "tests/test_dual.py", "tests/test_algo_lqr.py"),
      "GPS's step adaptation drops the policy term from J_prev and J_act"),
    M("pilco-no-cross-cov", "gpsexp/algos/pilco.py", "Sn = S + Sd + Cx + Cx.T", "Sn = S + Sd",
      ("tests/test_pilco.py",), "PILCO's propagation drops Cov[x, delta] + Cov[delta, x]"),
    M("tuning-goal-sign", "gpsexp/tuning.py", 'return -1.0 if goal == "max" else 1.0', "return 1.0",
      ("tests/test_tune.py",), "the tuning ranking minimizes a maximized metric"),
    # -- dual steps, trust region ----------------------------------------------------------------
    M("dual-excess-sign", "gpsexp/algos/dual.py", "np.maximum(kl - float(eps_t), 0.0)",
      "np.maximum(float(eps_t) - kl, 0.0)", ("tests/test_dual.py",), "excess_step raises lambda below the trust region"),
    M("dual-reference-floor", "gpsexp/algos/dual.py",
      "out = np.maximum(np.asarray(lam, dtype=np.float64) + float(lg_step) * kl, 0.0)",
      "out = np.asarray(lam, dtype=np.float64) - float(lg_step) * kl",
      ("tests/test_dual.py",), "the reference rule's additive step has the wrong sign"),
    M("adapt-step-ratio", "gpsexp/trajopt.py", "change = predicted / (2.0 * max(1e-4, predicted - actual))",
      "change = actual / (2.0 * max(1e-4, predicted - actual))", ("tests/test_trajopt.py",),
      "the step rule uses the actual improvement for the predicted one"),
    M("adapt-step-clip", "gpsexp/trajopt.py", "return float(np.clip(step_mult * change, min_mult, max_mult))",
      "return float(np.clip(step_mult * change, min_mult, max_mult * 10))", ("tests/test_trajopt.py",),
      "the step multiplier escapes its upper bound"),
    # -- the policy --------------------------------------------------------------------------------
    M("train-weight-normalization", "gpsexp/policy/train.py", "wn = weight / wsum", "wn = weight",
      ("tests/test_policy.py",), "the objective's weights are not normalized by their sum"),
    M("refit-fold-bias", "gpsexp/policy/mlp.py",
      "first.bias.add_(first.weight @ ((self.obs_mean - m_old) * s_old))",
      "first.bias.add_(first.weight @ ((m_old - self.obs_mean) * s_old))",
      ("tests/test_policy.py",), "the normalization refit folds the mean shift with the wrong sign"),
    M("refit-fold-scale", "gpsexp/policy/mlp.py", "first.weight.mul_((s_old / self.obs_scale)[None, :])",
      "first.weight.mul_((self.obs_scale / s_old)[None, :])", ("tests/test_policy.py",),
      "the normalization refit inverts the scale change"),
    M("normalize-forgotten", "gpsexp/policy/mlp.py",
      "return self.forward_normalized((obs - self.obs_mean) * self.obs_scale)",
      "return self.forward_normalized(obs)", ("tests/test_policy.py",), "the network forgets its input normalization"),
    M("fit-r2-no-mean", "gpsexp/policy/diagnostics.py", "sst = ((mu - mu.mean(axis=0)) ** 2).sum(axis=0)",
      "sst = (mu ** 2).sum(axis=0)", ("tests/test_policy.py", "tests/test_algo_gps.py"),
      "R^2 against the uncentred targets"),
    M("spread-variance", "gpsexp/policy/diagnostics.py", "sd = np.sqrt(np.mean(O.std(axis=0) ** 2, axis=-1))",
      "sd = np.mean(O.std(axis=0) ** 2, axis=-1)", ("tests/test_policy.py", "tests/test_algo_gps.py"),
      "the condition spread is a variance, not an rms std"),
    M("targets-time-index", "gpsexp/policy/diagnostics.py",
      'mu = np.einsum("tux,ntx->ntu", ctrl.K[steps], X) + ctrl.k[steps]',
      'mu = np.einsum("tux,ntx->ntu", np.roll(ctrl.K[steps], 1, axis=0), X) + ctrl.k[steps]',
      ("tests/test_policy.py", "tests/test_algo_gps.py"), "the targets use the gains of the previous time step"),
    M("cem-elites-off-by-one", "gpsexp/algos/weighted.py",
      "n = min(len(R), max(1, math.ceil(elite_fraction * len(R) - 1e-9)))",
      "n = min(len(R), max(1, math.ceil(elite_fraction * len(R) - 1e-9) + 1))",
      ("tests/test_algo_baselines.py",), "CEM keeps one elite too many"),
    M("noise-not-renormalized", "gpsexp/sampling.py", "xi /= np.maximum(xi.std(axis=1, keepdims=True), 1e-12)",
      "xi /= 1.0", ("tests/test_sampling.py",), "smoothed noise is not renormalized to unit variance"),
    M("perturb-global-std", "gpsexp/algos/policy_search.py", "    sd = X.std(axis=0)\n",
      "    sd = X.std(axis=(0, 1))\n", ("tests/test_mechanisms.py",),
      "the perturbation's scale is the state std over the whole horizon, not per step"),
    M("perturb-labels-unperturbed", "gpsexp/algos/policy_search.py",
      "parts += [(Xc, ts, w, False) for i, (X, ts, w, _) in enumerate(list(parts))",
      "parts += [(X, ts, w, False) for i, (X, ts, w, _) in enumerate(list(parts))",
      ("tests/test_mechanisms.py",), "the perturbed copies are the samples themselves"),
    M("clock-frequency", "gpsexp/policy/clock.py", "f = 2.0 * np.pi * (2.0 ** np.arange(int(n)))[None, :] * t",
      "f = np.pi * (2.0 ** np.arange(int(n)))[None, :] * t", ("tests/test_clock.py",),
      "the clock's features run at half the frequency"),
    M("clock-step-off-by-one", "gpsexp/policy/clock.py",
      "return self.inner.act(np.concatenate([obs, self.F[t]]), xi)",
      "return self.inner.act(np.concatenate([obs, self.F[min(t + 1, self.horizon - 1)]]), xi)",
      ("tests/test_clock.py",), "a clocked rollout acts on the next step's features"),
    M("dagger-older-every-step", "gpsexp/algos/policy_search.py",
      "parts += [(X, *((slice(None), 1.0) if o == 0 else strided(o)), ph) for o, X in enumerate(kept)]",
      "parts += [(X, slice(None), 1.0, ph) for o, X in enumerate(kept)]", ("tests/test_mechanisms.py",),
      "the earlier DART / DAgger states enter at every step"),
    # -- the KL step's carried slope and the GMM prior's blocks --------------------------------------
    M("slope-not-carried", "gpsexp/algos/local.py",
      "eta_max=cfg.eta_max, policy=policy, slope=self.slope)", "eta_max=cfg.eta_max, policy=policy)",
      ("tests/test_algo_lqr.py",), "a condition's KL step forgets the slope its last step measured"),
    M("slope-ignored", "gpsexp/trajopt.py", "    return x0 + (target - y0) / slope\n",
      "    return x0 + (y0 - target)\n", ("tests/test_trajopt.py",),
      "the dual search's one-point step ignores the given slope (always -1)"),
    M("best-pass-overwritten", "gpsexp/trajopt.py",
      "            problem.keep()  # the next pass must not overwrite it\n", "", ("tests/test_trajopt.py",),
      "the dual search's next pass writes over the best solution's work arrays"),
    M("estep-block-rows", "gpsexp/dynamics/gmm.py",
      "Z = (Ya[:n, :b + 1] @ Ca).reshape(n, K, b - a)",
      "Z = (Ya[:n, :b] @ Ca[:-1]).reshape(n, K, b - a)", ("tests/test_gmm.py",),
      "the blocked E-step drops a factor row of every block"),
    M("penalty-no-shrinkage", "gpsexp/dynamics/gmm.py", "        if self.shrinkage == 0:\n            return float(Psi[0, 0]",
      "        if True:\n            return float(Psi[0, 0]", ("tests/test_gmm.py",),
      "the objective's trace term ignores the shrinkage's data covariance"),
    M("held-not-committed", "gpsexp/algos/local.py",
      "        res = trajopt.StepResult(self.ctrl, self.eta, 0.0, 0, False, self.epsilon, mu, sigma, (), self.slope)\n"
      "        self.commit(res, dyn, cost)\n",
      "        res = trajopt.StepResult(self.ctrl, self.eta, 0.0, 0, False, self.epsilon, mu, sigma, (), self.slope)\n",
      ("tests/test_algo_gps.py",), "a held MDGPS step does not become the next step adaptation's model"),
    M("mdgps-stationary", "gpsexp/schema/algos.py", 'opt(PolicyConfig(clock=4), "the network and its training (MDGPS',
      'opt(PolicyConfig(clock=0), "the network and its training (MDGPS', ("tests/test_clock.py",),
      "algo=mdgps's network loses its clock default"),
    M("gps-stationary", "gpsexp/schema/algos.py", 'opt(PolicyConfig(clock=4, hidden=[256, 256]',
      'opt(PolicyConfig(clock=0, hidden=[256, 256]', ("tests/test_clock.py",),
      "algo=gps's network loses its clock default"),
    M("gps-dual-default", "gpsexp/schema/algos.py", 'alpha: float = opt(0.0, "dual step',
      'alpha: float = opt(0.01, "dual step', ("tests/test_dual.py",),
      "algo=gps steps lambda by default again (the walker's controllers fall with it)"),
    M("perturb-seed-dropped", "gpsexp/algos/policy_search.py",
      '            self.seed_rng = _rng_from_seed_state(state["perturb_seed"])\n',
      '            pass\n', ("tests/test_algo_gps.py",),
      "a resumed run's perturbed states come from the new process's seed, not the run's"),
    M("lag-caught-up-ignored", "gpsexp/watch.py", "    if gaps[-1] <= margin:  # the policy is where its controllers are now",
      "    if False:  # the policy is where its controllers are now", ("tests/test_watch.py",),
      "the lag warning fires at a policy that has just caught up with its controllers"),
    # -- the runner and the report -----------------------------------------------------------------
    M("aggregate-union", "gpsexp/runner/summary.py",
      "steps = sorted(set.intersection(*(set(c) for c in curves.values())))",
      "steps = sorted(set.union(*(set(c) for c in curves.values())))",
      ("tests/test_runner.py",), "the parent's curve takes steps that not every seed has"),
    M("mean-std-ddof", "gpsexp/runner/summary.py", "return float(vals.mean()), float(vals.std())",
      "return float(vals.mean()), float(vals.std(ddof=1)) if vals.size > 1 else 0.0", ("tests/test_runner.py",),
      "the seeds' std with ddof 1 where the schema says population std"),
    M("hash-neutral-ignored", "gpsexp/runner/resume.py",
      "    for path, value in (HASH_NEUTRAL.items() if neutral else ()):\n        core = without_keys(core, path, value, only_if=True)",
      "    for path, value in ():\n        core = without_keys(core, path, value, only_if=True)",
      ("tests/test_runner.py",), "resume no longer finds launches made before a neutral key existed"),
    M("stall-sign", "gpsexp/watch.py", "gain = (old - best) if goal == \"min\" else (best - old)",
      "gain = (best - old) if goal == \"min\" else (old - best)", ("tests/test_watch.py",),
      "the stall check reads a minimized metric as maximized"),
    M("report-align-union", "gpsexp/report/launches.py", "common = s if common is None else common & s",
      "common = s if common is None else common | s", ("tests/test_report.py", "tests/test_report_figures.py"),
      "the report aligns seeds on steps some did not log"),
    M("report-first-reach", "gpsexp/report/tables.py", "hit = (v <= thr) if goal == \"min\" else (v >= thr)",
      "hit = (v < thr) if goal == \"min\" else (v > thr)", ("tests/test_report_figures.py",),
      "samples to the threshold count only a strict pass"),
    M("gp-kernel-exponent", "gpsexp/gp.py", "return torch.exp(log_sf2)[:, None, None] * torch.exp(-0.5 * d2.clamp_min(0.0))",
      "return torch.exp(log_sf2)[:, None, None] * torch.exp(-1.0 * d2.clamp_min(0.0))", ("tests/test_pilco.py",),
      "the SE kernel's exponent is doubled"),
    M("gp-input-output-cov", "gpsexp/gp.py", "C = (Sigma @ (bq[:, :, None] * t * iL[:, None, :]).sum(1).T)  # (E, D)",
      "C = ((bq[:, :, None] * t * iL[:, None, :]).sum(1).T)  # (E, D)", ("tests/test_pilco.py",),
      "moment matching's input-output covariance forgets Sigma"),
]


def tree_copy(dst: Path) -> None:
    """The tracked files of the working tree into dst (plus untracked, not ignored ones)."""
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    for rel in out:
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def run_one(tree: Path, m: Mutant, timeout: float, kexpr: str | None) -> tuple[str, float]:
    f = tree / m.path
    text = f.read_text()
    olds, news = (m.old, m.new) if isinstance(m.old, tuple) else ((m.old,), (m.new,))
    if any(text.count(o) != 1 for o in olds):
        return "stale", 0.0
    mutated = text
    for o, n in zip(olds, news):
        mutated = mutated.replace(o, n)
    f.write_text(mutated)
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "NUMBA_CACHE_DIR": str(tree / ".numba")}
    env.pop("MLFLOW_TRACKING_URI", None)
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *m.tests]
    if kexpr:
        cmd += ["-k", kexpr]
    try:
        p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
        verdict = "survived" if p.returncode == 0 else ("killed" if p.returncode == 1 else f"error rc {p.returncode}")
    except subprocess.TimeoutExpired:
        verdict = "killed (timeout)"
    finally:
        f.write_text(text)
    return verdict, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="mutant ids")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--timeout", type=float, default=900)
    ap.add_argument("-k", dest="kexpr", default=None)
    a = ap.parse_args()
    mutants = list(MUTANTS)
    if a.only:
        unknown = sorted(set(a.only) - {m.id for m in mutants})
        if unknown:
            print(f"mutants.py: unknown mutant ids {unknown}", file=sys.stderr)
            return 2
        mutants = [m for m in mutants if m.id in a.only]
    if a.list:
        for m in mutants:
            print(f"{m.id:<28} {m.path:<32} {m.what}")
        return 0
    print(f"{len(mutants)} mutants; each runs its module's test files on a copy of the tree\n")
    head = f"{'mutant':<28} {'module':<32} {'tests':<48} {'result':<16} {'s':>6}"
    print(head)
    survived = 0
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp)
        tree_copy(tree)
        for m in mutants:
            verdict, sec = run_one(tree, m, a.timeout, a.kexpr)
            survived += verdict == "survived"
            tests = ",".join(Path(t).stem.removeprefix("test_") for t in m.tests)
            print(f"{m.id:<28} {m.path.removeprefix('gpsexp/'):<32} {tests:<48} {verdict:<16} {sec:6.0f}", flush=True)
    print(f"\n{survived} of {len(mutants)} survived")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
