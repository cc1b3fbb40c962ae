"""An algorithm built from Python gets exactly the CLI's settings, key by key."""
import dataclasses

import numpy as np
import pytest
from hydra.utils import get_class
from omegaconf import OmegaConf

from gpsexp.config import compose
from gpsexp.schema import ALGOS, GMMPriorConfig
from gpsexp.tasks import make_task


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


@pytest.fixture(scope="module")
def task():
    return make_task(OmegaConf.to_container(compose(["task=reach2d"]), resolve=True)["task"])


@pytest.mark.parametrize("name", sorted(ALGOS))
def test_python_built_algorithm_has_the_cli_config(name, task):
    cli = OmegaConf.to_container(compose(["task=reach2d", f"algo={name}"]), resolve=True)
    cls = ALGOS[name]
    target = get_class(cls._target_)
    # the option's own dataclass when it is a variant of its class's (rwr_nn: RWR with a network)
    cfg = None if target.Config is cls else cls()
    algo = target(task, cfg, prior=GMMPriorConfig(), samples=cli["samples"], rng=np.random.default_rng(0))
    assert type(algo.cfg) is cls
    built = _flat(OmegaConf.to_container(OmegaConf.structured(algo.cfg), resolve=True))
    composed = _flat(cli["algo"])
    assert sorted(built) == sorted(composed)
    for key in composed:
        assert built[key] == composed[key], f"algo.{key}: Python {built[key]!r}, CLI {composed[key]!r}"
    assert {f.name for f in dataclasses.fields(cls)} == {k.split(".")[0] for k in composed}
