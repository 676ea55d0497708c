"""reproduce under both readings: report folders per reading and task, and the side-by-side index."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from momentctl import tasks
from momentctl.workflows import ReproduceConfig, reproduce


def test_reproduce_writes_both_readings(tmp_path, monkeypatch):
    tiny = tasks.get("circle-to-circle").with_(name="tiny-circle", T=2.0, tau=0.1)
    monkeypatch.setitem(tasks._REGISTRY, "tiny-circle", tiny)
    cfg = ReproduceConfig(ppo_timesteps=640, seeds=(0,), n_eval=300, w2_n=100, apg_iterations=3)
    assert cfg.readings == ("independent", "functional")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = reproduce(["tiny-circle"], tmp_path, cfg, progress=False)
    assert set(out) == {"independent/tiny-circle", "functional/tiny-circle"}
    ind = pd.read_csv(out["independent/tiny-circle"]["csv"], comment="#")
    fun = pd.read_csv(out["functional/tiny-circle"]["csv"], comment="#")
    assert np.isfinite(ind["w2_bound"]).all() and np.isnan(fun["w2_bound"]).all()
    rep = out["functional/tiny-circle"]["report"].read_text()
    assert "functional reading" in rep and "Functional reading" in rep and "no reachability bound" in rep
    assert out["functional/tiny-circle"]["fig:paper"].exists()  # paper-style figure, 30 robots marked
    index = (tmp_path / "README.md").read_text()
    assert "| tiny-circle | ocp-inf |" in index and "| independent | functional |" in index
    assert "functional/tiny-circle/report.md" in index


def test_reproduce_config_rejects_bad_readings():
    with pytest.raises(ValueError, match="readings"):
        ReproduceConfig(readings=("monotone",))
    with pytest.raises(ValueError, match="readings"):
        ReproduceConfig(readings=())
