"""The report's constants and the figures' specification (PaperFigure, FIGURES), shared by its modules."""
from __future__ import annotations

from dataclasses import dataclass, replace


_METRICS = ("target_distance", "distance_travelled")

# Success threshold per task metric: metric name -> (goal, threshold). "min": reached when the
# metric is <= threshold, "max": when >= threshold. Override with --threshold [task:]metric=value.
THRESHOLDS: dict[str, tuple[str, float]] = {
    # peg: tip within 1 cm of the slot bottom (the slot is 0.15 deep); octopus, reach2d: of the target
    "target_distance": ("min", 0.01),
    # swimmer: 1 m travelled in the 20 s episode
    "distance_travelled": ("max", 1.0),
}

LOG_DECADES = 1.5  # auto log-scale y axis when max/min of the mean curves exceeds 10**LOG_DECADES

# summary column -> metric names, newest first (COMMON.md `time/...`; older runs `time_..._s`)
_TIMES = {
    "time_iteration_s": ("time/iteration_s", "time_iteration_s"),
    "time_sample_s": ("time/sample_s", "time_sample_s"),
    "time_fit_s": ("time/fit_s", "time_fit_s"),
    "time_opt_s": ("time/opt_s", "time_opt_s"),
}

BAND_NOTE = "line: mean over seeds; band: min-max over seeds"

# Methods that use the dynamics prior (the prior group): ours (lqr; gps and mdgps for their
# controllers) and REPS (20 + 500) for the dynamics its pseudo-rollouts run through. reps, rwr,
# cem (and their _nn network variants), pilco (GP dynamics) and ilqg (true model) ignore it: their
# legends, tables and configurations carry no prior.
PRIOR_ALGOS = frozenset({"lqr", "gps", "mdgps", "reps_pseudo"})

# legend names (the paper's) and the order methods are listed in
METHOD_NAMES = {"lqr": "ours (lqr)", "gps": "ours (GPS)", "mdgps": "ours (MDGPS)", "reps": "REPS",
                "reps_pseudo": "REPS", "rwr": "RWR", "cem": "CEM", "pilco": "PILCO",
                "ilqg": "iLQG (true model)", "rwr_nn": "RWR", "cem_nn": "CEM", "reps_nn": "REPS"}
_METHOD_ORDER = ("lqr", "gps", "mdgps", "reps", "reps_pseudo", "rwr", "cem", "pilco", "reps_nn", "rwr_nn",
                 "cem_nn", "ilqg")


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's figures: panels ((task, title), ...) and the methods drawn by default;
    policy: draw the noise-free policy on the training (solid, ``policy_<metric>``) and test
    (dashed, ``test_<metric>``) conditions instead of the samples' ``<metric>``."""

    number: str
    title: str
    panels: tuple
    methods: frozenset
    policy: bool

    @property
    def tasks(self) -> tuple:
        return tuple(t for t, _ in self.panels)

    def only(self, tasks) -> "PaperFigure":
        """The figure with just the panels of ``tasks`` (in the paper's order); all if None."""
        return self if not tasks else replace(self, panels=tuple(p for p in self.panels if p[0] in tasks))


FIGURES = {
    "1": PaperFigure("1", "Figure 1: learning linear-Gaussian controllers",
                     (("peg2d", "2D insertion"), ("peg3d", "3D insertion"), ("octopus", "octopus arm"),
                      ("swimmer", "swimming")),
                     frozenset({"lqr", "reps", "reps_pseudo", "rwr", "cem", "pilco", "ilqg"}), policy=False),
    "2": PaperFigure("2", "Figure 2: neural network policies",
                     (("peg2d_holes", "2D insertion"), ("peg3d_holes", "3D insertion"), ("swimmer", "swimming"),
                      ("walker", "walking")),
                     frozenset({"gps", "mdgps", "reps_nn", "rwr_nn", "cem_nn"}), policy=True),
}

PEG_LENGTH = 0.5  # Section 5.1: "the peg is 0.5 units long": a target_distance above it is no insertion
PEG_TASKS = ("peg2d", "peg3d", "peg2d_holes", "peg3d_holes")
STRIP_IMAGES = 5  # renders per Figure 1 panel strip (evenly spaced over the logged iterations)
_YLABELS = {"peg": "distance peg end - slot bottom", "octopus": "distance to target",
            "swimmer": "distance travelled (m)", "walker": "distance travelled upright (m; fall = 0)"}


class ReportError(RuntimeError):
    """The report cannot be made (one-line message; exit code 2)."""
