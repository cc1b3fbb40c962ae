"""The chaos check at 10 seeded random kill points (tests/test_reliability.py runs 3 in CI).

    python benchmarks/chaos.py [--points 10] [--seed 0]

A GPS run on reach2d (4 iterations, 3 samples) is SIGKILLed at a random arrival at a random kill
point (``gpsexp.faults``: inside the policy step, halfway through an artifact's write, before an
MLflow metrics batch), then resumed with ``resume=true``; each outcome is compared with one
uninterrupted run, every metric of every step and the final checkpoint bit for bit. Prints one
line per point and exits 1 if any differs. About 25 s per point on 2 cores.
"""
from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
from tests import chaos  # noqa: E402

# arrivals in one uninterrupted 4-iteration run (counted): 4 policy steps, 8 artifact writes, 8
# metrics batches; a kill drawn past the last arrival would not kill, so the draws stay inside
ARRIVALS = {"policy_step": 4, "artifact_write": 8, "metrics_write": 8}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    points = [(p := rng.choice(sorted(ARRIVALS)), rng.randint(1, ARRIVALS[p])) for _ in range(a.points)]
    with tempfile.TemporaryDirectory(prefix="gpsexp-chaos-") as tmp:
        t0 = time.time()
        ref = chaos.reference(Path(tmp) / "reference")
        print(f"uninterrupted run: {time.time() - t0:.1f} s")
        bad = 0
        for i, (point, n) in enumerate(points):
            t0 = time.time()
            rc, *got = chaos.kill_and_resume(Path(tmp) / f"kill{i}", f"{point}:{n}")
            diff = chaos.same(ref, tuple(got))
            killed = rc in (-9, 137)
            bad += bool(diff) or not killed
            verdict = "identical" if not diff else "DIFFERS: " + ", ".join(diff[:5])
            print(f"{point}:{n:<3d} killed {'yes' if killed else f'no (rc {rc})'}  resumed {verdict}  "
                  f"{time.time() - t0:.1f} s")
    print(f"{a.points - bad} of {a.points} kill points resume bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
