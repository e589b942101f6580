"""Figures show every row they are given."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import pandas as pd
from assured_marl import plots


def test_the_scaling_figure_shows_every_plant_however_large():
    # the 16-robot, 48-room plant sits at 768 robots x rooms, past the axis the smaller plants need
    table = pd.DataFrame(
        [
            {"path": "monolithic", "robots": 2, "rooms": 6, "states": 106_000, "stage2_s": 4.0},
            {"path": "compositional", "robots": 8, "rooms": 24, "states": 87_051, "stage2_s": 109.0},
            {"path": "compositional", "robots": 16, "rooms": 48, "states": 118_594, "stage2_s": 161.0},
        ]
    )
    axes = plots.figure_scaling(table)
    for ax in axes:
        lo, hi = ax.get_xlim()
        xs = [x for line in ax.get_lines() for x in line.get_xdata()]
        assert sorted(xs) == [12, 192, 768]
        assert all(lo < x < hi for x in xs)
        assert sorted(t.get_text() for t in ax.texts) == ["16x48", "2x6", "8x24"]
    plots.plt.close(axes[0].figure)
