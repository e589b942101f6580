"""Sweep configurations: how a file becomes cells, and one real cell run (seconds, not minutes)."""

from __future__ import annotations

import pandas as pd
import pytest
from assured_marl.paths import DATA, ROOT
from assured_marl.sweep import SweepError, load_config, run_sweep


def _study(tmp_path, extra: str = "") -> tuple:
    sub = tmp_path / "study"
    sub.mkdir()
    (sub / "plant.yaml").write_text((DATA / "examples" / "q_two_routes.yaml").read_text())
    (sub / "sweep.yaml").write_text(
        "domains: [plant.yaml]\noutput: out\nseeds: [0]\nepisodes: 2\nconditions: [unconstrained]\n" + extra
    )
    return sub, sub / "sweep.yaml"


def test_sweep_paths_are_relative_to_the_config_file(tmp_path, monkeypatch):
    sub, config = _study(tmp_path)
    monkeypatch.chdir(ROOT)  # the config's folder, not the current one, anchors its paths
    conf, cells = load_config(config)
    assert conf["output"] == str(sub / "out")
    assert [c.path for c in cells] == [str(sub / "plant.yaml")] and cells[0].domain == "plant.yaml"
    res = run_sweep(config, workers=1)
    assert (res["ran"], res["failed"]) == (1, 0)
    assert (sub / "out" / "cells" / f"{cells[0].id}.csv").exists()


def test_every_field_of_a_cell_is_the_one_the_file_gives(tmp_path):
    _, config = _study(tmp_path, "alpha: [0.25]\ngamma: [0.6]\nepsilon: [0.4]\ndiscount_seconds: [0, 30]\n")
    _, cells = load_config(config)
    assert [(c.alpha, c.gamma, c.epsilon, c.discount_seconds, c.seed, c.episodes) for c in cells] == [
        (0.25, 0.6, 0.4, 0.0, 0, 2),
        (0.25, 0.6, 0.4, 30.0, 0, 2),
    ]
    assert cells[0].conditions == ("unconstrained",) and cells[0].id != cells[1].id
    res = run_sweep(config, workers=1)
    assert (res["ran"], res["failed"]) == (2, 0)
    rows = pd.concat(pd.read_csv(tmp_path / "study" / "out" / "cells" / f"{c.id}.csv") for c in cells)
    assert sorted(rows["discount_seconds"].unique()) == [0.0, 30.0]


@pytest.mark.parametrize(
    "extra, message",
    [
        ("discount_seconds: [-1]\n", r"sweep.yaml: discount_seconds: must be 0 \(per decision\) or in .*got -1.0"),
        ("alpha: [0]\n", r"sweep.yaml: alpha: must be a number in \[0, 1\] above 0 \(got 0.0\)"),
        ("gamma: [fast]\n", r"sweep.yaml: gamma: expected numbers \(got 'fast'\)"),
    ],
)
def test_a_bad_learner_value_is_refused_before_any_cell_runs(tmp_path, extra, message):
    _, config = _study(tmp_path, extra)
    with pytest.raises(SweepError, match=message):
        load_config(config)
