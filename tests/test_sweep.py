"""Sweep configurations: how a file becomes cells, and one real cell run (seconds, not minutes)."""

from __future__ import annotations

import dataclasses
import hashlib

import pandas as pd
import pytest
from assured_marl.paths import DATA, ROOT
from assured_marl.sweep import SweepError, load_config, run_sweep


def _study(tmp_path, extra: str = "") -> tuple:
    """A folder with a plant and a sweep over it; ``extra`` lines replace the defaults' keys."""
    sub = tmp_path / "study"
    sub.mkdir()
    (sub / "plant.yaml").write_text((DATA / "examples" / "q_two_routes.yaml").read_text())
    fields = {
        "domains": "[plant.yaml]",
        "output": "out",
        "seeds": "[0]",
        "episodes": "2",
        "conditions": "[unconstrained]",
    }
    for line in extra.splitlines():
        key, _, value = line.partition(": ")
        fields[key] = value
    (sub / "sweep.yaml").write_text("".join(f"{k}: {v}\n" for k, v in fields.items()))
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
    _, config = _study(
        tmp_path, "alpha: [0.25]\ngamma: [0.6]\nepsilon: [0.4]\ndiscount_seconds: [0, 30]\ngreedy_every: 1\n"
    )
    _, cells = load_config(config)
    assert [(c.alpha, c.gamma, c.epsilon, c.discount_seconds, c.seed, c.episodes, c.greedy_every) for c in cells] == [
        (0.25, 0.6, 0.4, 0.0, 0, 2, 1),
        (0.25, 0.6, 0.4, 30.0, 0, 2, 1),
    ]
    assert cells[0].id != dataclasses.replace(cells[0], greedy_every=5).id  # a resumed sweep never mixes cadences
    assert cells[0].conditions == ("unconstrained",) and cells[0].id != cells[1].id
    res = run_sweep(config, workers=1)
    assert (res["ran"], res["failed"]) == (2, 0)
    rows = pd.concat(pd.read_csv(tmp_path / "study" / "out" / "cells" / f"{c.id}.csv") for c in cells)
    assert sorted(rows["discount_seconds"].unique()) == [0.0, 30.0]
    assert (rows["greedy_every"] == 1).all() and rows.greedy_finished.notna().all()  # rolled out after both episodes


@pytest.mark.parametrize(
    "extra, message",
    [
        ("discount_seconds: [-1]\n", r"sweep.yaml: discount_seconds: must be 0 \(per decision\) or in .*got -1.0"),
        ("alpha: [0]\n", r"sweep.yaml: alpha: must be a number in \[0, 1\] above 0 \(got 0.0\)"),
        ("gamma: [fast]\n", r"sweep.yaml: gamma: expected numbers \(got 'fast'\)"),
        ("seeds: [-1]\n", r"sweep.yaml: seeds: must be >= 0 \(got -1\)"),
        ("episodes: 1000000000000\n", r"sweep.yaml: .*above --max-episodes .* in each cell"),
        (
            "discount_seconds: [" + "1" * 330 + "]\n",
            r"sweep.yaml: discount_seconds: number too large \(got a 330-digit number\)",
        ),
        ("discount_seconds: [.nan]\n", r"sweep.yaml: discount_seconds: must be 0 .*got nan"),
        ("greedy_every: 0\n", r"sweep.yaml: greedy_every: must be a whole number >= 1 \(got 0\)"),
    ],
)
def test_a_grid_that_cannot_run_is_refused_at_load(tmp_path, extra, message):
    _, config = _study(tmp_path, extra)
    with pytest.raises(SweepError, match=message):
        load_config(config)


def test_an_edited_domain_file_or_another_file_of_the_same_name_is_a_new_cell(tmp_path):
    _, config = _study(tmp_path)
    _, before = load_config(config)
    plant = tmp_path / "study" / "plant.yaml"
    plant.write_text(plant.read_text().replace("c3_risk: 0.2", "c3_risk: 0.05"))
    _, after = load_config(config)
    assert before[0].domain == after[0].domain and before[0].id != after[0].id
    assert after[0].domain_sha256 == hashlib.sha256(plant.read_bytes()).hexdigest()


def test_a_value_listed_twice_or_minus_zero_is_one_cell(tmp_path):
    _, config = _study(tmp_path, "seeds: [0, 0]\ndiscount_seconds: [0, -0.0]\ngamma: [0.0, -0.0]\n")
    _, cells = load_config(config)
    assert len(cells) == 1 and cells[0].discount_seconds == 0.0 and str(cells[0].gamma) == "0.0"


def test_the_sweep_never_writes_over_the_users_files(tmp_path):
    sub, config = _study(tmp_path)
    config.write_text(config.read_text().replace("output: out", "output: ."))
    before = {p.name: p.read_bytes() for p in sub.iterdir()}
    with pytest.raises(
        SweepError,
        match=r"sweep.yaml: output: folder holds files a sweep did not write \(got \['plant.yaml', 'sweep.yaml'\]",
    ):
        run_sweep(config, workers=1)
    assert {p.name: p.read_bytes() for p in sub.iterdir()} == before
    # its own folder it resumes in
    config.write_text(config.read_text().replace("output: .", "output: out"))
    assert run_sweep(config, workers=1)["ran"] == 1
    assert run_sweep(config, workers=1)["done_before"] == 1


def test_a_bad_domain_file_is_refused_at_load_in_one_line(tmp_path):
    sub, config = _study(tmp_path)
    (sub / "plant.yaml").write_text((sub / "plant.yaml").read_text().replace("count: 1", "count: 0"))
    with pytest.raises(SweepError, match=r"sweep.yaml: domains: .*plant.yaml: robots.count: must be >= 1 \(got 0\)"):
        load_config(config)
    assert not (sub / "out").exists()
