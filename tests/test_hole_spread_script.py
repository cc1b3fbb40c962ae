"""scripts/hole_spread.py: the method a run belongs to, from its logged parameters (the label the
study's table and figure use)."""
import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("hole_spread", Path(__file__).parents[1] / "scripts" / "hole_spread.py")
hole_spread = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hole_spread)


@pytest.mark.parametrize("params, label", [
    ({"algo.name": "gps", "algo.policy.clock": "0"}, "GPS"),
    ({"algo.name": "mdgps", "algo.policy.clock": "0"}, "MDGPS"),
    ({"algo.name": "mdgps", "algo.policy.clock": "4"}, "MDGPS (clock)"),
    ({"algo.name": "mdgps", "algo.policy.clock": "4", "algo.sample_on_policy": "True"}, "on-policy MDGPS (clock)"),
    ({"algo.name": "mdgps", "algo.shared_step": "True", "algo.policy.clock": "0"}, "MDGPS (reference blind peg)"),
    ({"algo.name": "gps", "algo.dual_update": "reference", "algo.policy.clock": "4"}, "GPS (BADMM-like dual, clock)"),
    ({"algo.name": "mdgps", "algo.policy.clock": "4", "tags.variant": "augment10"}, "MDGPS (clock, augment10)"),
])
def test_method_of_names_the_algorithm_and_its_mechanisms(params, label):
    assert hole_spread.method_of(params) == label
