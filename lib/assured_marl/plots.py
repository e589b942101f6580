"""Figures, named after the paper's. Each function takes data (a results table, a domain) and
draws on ``ax``/``axes`` it is given or makes; it computes nothing it could be handed.

Colours: unconstrained red, constrained blue, as in the paper's Figures 3 and 4.
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

from assured_marl.domain import Domain
from assured_marl.paths import FIGURES

STYLE = Path(__file__).with_name("paper.mplstyle")
COLOURS = {"unconstrained": "#d62728", "constrained": "#1f77b4"}
PATH_COLOURS = {"monolithic": "#d62728", "symbolic (dd)": "#7f7f7f", "compositional": "#1f77b4"}
"""Stage 2's paths in the scale figures: the joint model red, Storm's dd engine grey, composition blue."""


def use_style() -> None:
    """Use the paper's matplotlib style (``paper.mplstyle``)."""
    plt.style.use(STYLE)


def save(fig, name: str, folder: str | Path = FIGURES) -> list[Path]:
    """Save ``fig`` as ``name.png`` and ``name.pdf``, each written atomically. PNG and PDF
    metadata carry no date, so the same data give the same files."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for ext, meta in (
        ("png", {"Software": None}),
        ("pdf", {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None}),
    ):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, metadata=meta)
        path = folder / f"{name}.{ext}"
        tmp = path.with_suffix(f".{ext}.tmp")
        tmp.write_bytes(buf.getvalue())
        tmp.replace(path)
        out.append(path)
    return out


def _mean_band(g: pd.DataFrame, column: str):
    g = g[g[column].notna()]  # greedy columns are empty at episodes without rollouts
    stats = g.groupby("episode")[column].agg(["mean", "std", "count"])
    half = 1.96 * stats["std"].fillna(0) / np.sqrt(stats["count"])
    return stats.index.to_numpy(), stats["mean"].to_numpy(), half.to_numpy()


def _met_episodes(g: pd.DataFrame, share: float = 0.8) -> np.ndarray:
    """Episodes in which the greedy policies of at least ``share`` of the seeds meet all of
    C1-C3 (``greedy_meets_c1_c3``)."""
    if "greedy_meets_c1_c3" not in g:
        return np.array([], dtype=int)
    met = g.loc[g.greedy_meets_c1_c3.notna(), ["episode", "greedy_meets_c1_c3"]].astype({"greedy_meets_c1_c3": bool})
    rate = met.groupby("episode")["greedy_meets_c1_c3"].mean()
    return rate.index[rate.to_numpy() >= share].to_numpy()


def _learners(learning: pd.DataFrame) -> pd.DataFrame:
    """The learners' rows (the baselines that do not learn have no greedy curves)."""
    return learning[learning.condition.isin(tuple(COLOURS)[:2])]


def _series(ax, learning: pd.DataFrame, column: str, *, triangles: bool = False, smooth: int = 1):
    """Each learner condition's curve of ``column`` (mean over seeds, 95 % band); with
    ``triangles``, a triangle marks each episode in which the greedy policies of at least 0.8 of
    the seeds meet all of C1-C3, unless they do at every rolled-out episode, which a line of
    text then says instead of a triangle on every point; ``smooth`` > 1 draws the running mean
    over that many episodes."""
    notes = []
    for cond, g in _learners(learning).groupby("condition", sort=False):
        if column not in g:
            continue
        x, m, h = _mean_band(g, column)
        if len(x) == 0:
            continue
        points = max(1, round(smooth / float(np.median(np.diff(x))))) if len(x) > 1 else 1
        if points > 1:  # the greedy columns have a point every few episodes: smooth over episodes, not points
            m = pd.Series(m).rolling(points, min_periods=1).mean().to_numpy()
            h = pd.Series(h).rolling(points, min_periods=1).mean().to_numpy()
        colour = COLOURS.get(cond)
        ax.plot(x, m, color=colour, label=cond, linewidth=1)
        ax.fill_between(x, m - h, m + h, color=colour, alpha=0.2, linewidth=0)
        if triangles:
            marks = _met_episodes(g)
            if len(marks) == len(x):
                notes.append((cond, colour))
                continue
            idx = np.searchsorted(x, marks)
            ax.plot(marks, m[idx], linestyle="none", marker="^", markersize=3, color=colour)
    for k, (cond, colour) in enumerate(notes):
        ax.text(
            0.02, 0.04 + 0.07 * k, f"{cond}: meets C1-C3 at every rolled-out episode", transform=ax.transAxes,
            color=colour, fontsize=6,
        )  # fmt: skip


def _bound(ax, value: float, label: str, *, vertical: bool = False, linestyle: str = ":") -> None:
    """A constraint's bound as a thin black line, labelled for the legend."""
    (ax.axvline if vertical else ax.axhline)(value, color="k", linestyle=linestyle, linewidth=1, label=label)


def figure_3_battery(learning: pd.DataFrame, domain: Domain, axes=None):
    """Battery left per robot per episode, constrained against unconstrained (mean over seeds, 95 %
    band): the top row is the learning episode itself (epsilon-greedy), the bottom row the greedy
    policy after it. A triangle marks an episode in which the greedy policies of at least 0.8 of
    the seeds meet all of C1-C3; the dotted line is C2's bound."""
    n = domain.robots
    if axes is None:
        _, axes = plt.subplots(2, n, sharey=True, sharex=True, figsize=(3.5 * n, 5.4), squeeze=False)
    for i in range(n):
        for row, (column, what) in enumerate(
            ((f"battery_robot_{i + 1}", "learning episode"), (f"greedy_battery_robot_{i + 1}", "greedy policy"))
        ):
            ax = axes[row][i]
            _series(ax, learning, column, triangles=row == 1)
            _bound(ax, domain.constraints.c2_battery, f"C2 bound {domain.constraints.c2_battery:g}")
            ax.set_title(f"Robot {i + 1}: {what}")
            ax.set_ylim(0, 1.05)
        axes[1][i].set_xlabel("episode")
    axes[0][0].set_ylabel("battery left (fraction)")
    axes[1][0].set_ylabel("battery left (fraction)")
    axes[0][-1].legend(loc="lower right", fontsize=6)
    fig = axes[0][0].figure
    fig.suptitle("Figure 3: battery conservation (triangles: greedy policies of >= 0.8 of seeds meet C1-C3)", y=1.0)
    return axes


def figure_4_risk(learning: pd.DataFrame, domain: Domain, axes=None):
    """Joint risk per episode with C3's bound: the learning episode (left) and the greedy policy
    after it (right); bands and triangles as in Figure 3."""
    if axes is None:
        _, axes = plt.subplots(1, 2, sharey=True, figsize=(8, 3.4))
    for ax, (column, what) in zip(axes, (("joint_risk", "learning episode"), ("greedy_joint_risk", "greedy policy"))):
        _series(ax, learning, column, triangles=column.startswith("greedy"))
        _bound(ax, domain.constraints.c3_risk, f"C3 bound {domain.constraints.c3_risk:g}")
        ax.set_xlabel("episode")
        ax.set_title(what)
        ax.set_ylim(bottom=0)
    axes[0].set_ylabel("joint risk")
    axes[0].legend(loc="upper right", fontsize=7)
    axes[0].figure.suptitle(
        "Figure 4: accumulated risk (triangles: greedy policies of >= 0.8 of seeds meet C1-C3)", y=1.02
    )
    return axes


BASELINE_COLOURS = {
    "random_constrained": "#8c8c8c",
    "plan": "#e69f00",
    "hand_rule_constrained": "#2ca02c",
    "random_unconstrained": "#c5b0d5",
    "hand_rule_unconstrained": "#9467bd",
}
"""Bands of the baselines that do not learn, in ``figure_learning``."""


def _baseline_band(ax, learning: pd.DataFrame, column: str) -> None:
    """Each baseline's mean over its episodes, with a 95 % interval over seeds, as a band."""
    for cond, colour in BASELINE_COLOURS.items():
        g = learning[learning.condition == cond]
        if g.empty or column not in g:
            continue
        per_seed = g.groupby("seed")[column].mean().dropna()
        if per_seed.empty:
            continue
        m = per_seed.mean()
        h = 1.96 * per_seed.std(ddof=1) / np.sqrt(len(per_seed)) if len(per_seed) > 1 else 0.0
        ax.axhspan(m - h, m + h, color=colour, alpha=0.25, linewidth=0)
        ax.axhline(m, color=colour, linewidth=0.8, linestyle="--", label=cond.replace("_", " "))


def figure_learning(learning: pd.DataFrame, domain: Domain, axes=None, smooth: int = 10):
    """What the learners learn, against the baselines that do not learn: at every rolled-out
    episode, the greedy joint policy's share of rollouts that finish, its mission time (finished rollouts),
    its average and its worst idleness, per learner condition with 95 % bands over seeds (running
    mean over ``smooth`` episodes); each baseline is a horizontal band (its mean over all its
    episodes, 95 % interval over seeds)."""
    if axes is None:
        _, axes = plt.subplots(2, 2, figsize=(9, 6.2), sharex=True)
    axes = np.asarray(axes).ravel()
    panels = (
        ("greedy_finished", "c1_ok", "share that finishes"),
        ("greedy_mission_time", "mission_time", "mission time (s)"),
        ("greedy_avg_idleness", "avg_idleness", "average idleness (s)"),
        ("greedy_worst_idleness", "worst_idleness", "worst idleness (s)"),
    )
    for ax, (greedy, base, label) in zip(axes, panels):
        _baseline_band(ax, learning, base)
        _series(ax, learning, greedy, smooth=smooth)
        ax.set_ylabel(f"greedy policy: {label}")
    axes[0].axhline(domain.constraints.c1_finished, color="k", linestyle=":", linewidth=1, label="C1 bound")
    axes[0].set_ylim(0, 1.05)
    for ax in axes[2:]:
        ax.set_xlabel("episode")
    fig = axes[0].figure
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.965), ncol=4, fontsize=7)
    if learning.condition.isin(tuple(BASELINE_COLOURS)).any():
        fig.suptitle("Learning against policies that do not learn (bands: baselines)", y=1.05)
    else:  # a run without baselines: the bands are the learners' own 95 % intervals
        fig.suptitle("Learning: the greedy joint policy as it learns (95 % bands over seeds)", y=1.05)
    return axes


CERT_COLOURS = {"constrained": "#1f77b4", "unconstrained": "#d62728", "shielded": "#2ca02c"}


def figure_certificates(certificates: pd.DataFrame, domain: Domain, axes=None):
    """Learn inside the mask, learn freely, or learn freely and shield afterwards: per learned
    policy, Storm's worst-case P(finished) against its worst-case risk on the AMDP (left; hollow
    markers break C2), and the share of the decisions it can reach whose observations its
    learners met (right)."""
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(9, 3.6), gridspec_kw={"width_ratios": [1.4, 1]})
    ax = axes[0]
    conds = [c for c in CERT_COLOURS if c in set(certificates.condition)]
    for k, cond in enumerate(conds):
        g = certificates[certificates.condition == cond]
        colour = CERT_COLOURS[cond]
        risk = np.minimum(g["risk"].to_numpy(dtype=float), 1.0)  # a larger worst case is drawn at 1
        ok = g["C2"].to_numpy(dtype=bool)
        p = g["P(finished)"].to_numpy(dtype=float)
        label = f"{cond}: {int(g.certified.sum())} of {len(g)} certified"
        size = 90 / (k + 1)  # later conditions smaller, so that one drawn on another leaves it visible
        if ok.any():
            ax.scatter(risk[ok], p[ok], color=colour, s=size, label=label, zorder=2 + k)
            label = None
        if (~ok).any():
            ax.scatter(risk[~ok], p[~ok], facecolor="none", edgecolor=colour, s=size, label=label, zorder=2 + k)
    _bound(ax, domain.constraints.c1_finished, f"C1 bound {domain.constraints.c1_finished:g}")
    _bound(ax, domain.constraints.c3_risk, f"C3 bound {domain.constraints.c3_risk:g}", vertical=True, linestyle="--")
    ax.set_xlabel("worst-case joint risk (Storm; over 1 drawn at 1)")
    ax.set_ylabel("worst-case P(finished) (Storm)")
    ax.set_xlim(0, 1.05)
    ax.set_ylim(-0.03, 1.03)
    ax.legend(fontsize=6, loc="center right")
    ax.set_title("worst case on the AMDP (hollow: breaks C2)")
    ax = axes[1]
    if "coverage" in certificates:
        for k, cond in enumerate(conds):
            g = certificates[certificates.condition == cond]
            y = g["coverage"].to_numpy(dtype=float)
            x = k + np.linspace(-0.15, 0.15, len(y)) if len(y) > 1 else np.array([k])
            ax.scatter(x, y, color=CERT_COLOURS[cond], s=14)
            ax.plot([k - 0.25, k + 0.25], [np.nanmean(y)] * 2, color="k", linewidth=1)
        ax.set_xticks(range(len(conds)), conds)
        ax.set_ylim(0, 1.03)
        ax.set_ylabel("coverage: decisions with every observation seen")
        ax.set_title("what the learners met (bar: mean)")
    axes[0].figure.suptitle("Certificates: learn inside the mask, learn freely, or shield afterwards", y=1.03)
    return axes


def figure_1_map(domain: Domain, ax=None):
    """The plant: rooms at their positions, one line per route labelled by hallway; radioactive
    rooms in red. Stands in for the paper's Figure 1, which its text does not contain."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5))
    pos = {r.id: (r.x, r.y) for r in domain.rooms}
    seen: dict[tuple[int, int], int] = {}
    for rt in domain.routes:
        key = (min(rt.a, rt.b), max(rt.a, rt.b))
        k = seen.get(key, 0)
        seen[key] = k + 1
        (x0, y0), (x1, y1) = pos[rt.a], pos[rt.b]
        # parallel routes between the same rooms bow out to either side
        bow = (
            0.0
            if k == 0 and sum(1 for r in domain.routes if (min(r.a, r.b), max(r.a, r.b)) == key) == 1
            else (0.18 if k % 2 == 0 else -0.18) * (1 + k // 2)
        )
        mx, my = (x0 + x1) / 2, (y0 + y1) / 2
        nx, ny = -(y1 - y0), (x1 - x0)
        cx, cy = mx + bow * nx, my + bow * ny
        t = np.linspace(0, 1, 30)
        xs = (1 - t) ** 2 * x0 + 2 * (1 - t) * t * cx + t**2 * x1
        ys = (1 - t) ** 2 * y0 + 2 * (1 - t) * t * cy + t**2 * y1
        ax.plot(xs, ys, color="#c44", linewidth=1.2, zorder=1)
        lx, ly = xs[15], ys[15]
        ax.annotate(
            f"{rt.via}\n{rt.energy:g}",
            (lx, ly),
            fontsize=7,
            ha="center",
            va="center",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
            zorder=3,
        )
    for r in domain.rooms:
        colour = "#f4a3a3" if r.radioactive else "#dde7f3"
        ax.scatter([r.x], [r.y], s=900, color=colour, edgecolor="k", zorder=2)
        ax.annotate(f"{r.id}\n{r.name}", (r.x, r.y), ha="center", va="center", fontsize=7, zorder=4)
    ax.scatter([], [], s=80, color="#f4a3a3", edgecolor="k", label="radioactive")
    ax.plot([], [], color="#c44", label="route: hallway, worst-case energy")
    ax.set_aspect("equal")
    ax.margins(0.15)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=7)
    ax.set_title(f"Figure 1 (reconstructed): {domain.name}, start in room {domain.start}")
    return ax


def table_2_constraints(table: pd.DataFrame, ax=None):
    """Table 2 (the constraints and their PCTL) with stage 2's values, drawn as a figure."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8.5, 0.45 + 0.32 * len(table)))
    ax.axis("off")

    def fmt(x):
        return (
            "-"
            if x is None or (isinstance(x, float) and np.isnan(x))
            else (
                ("pass" if x else "FAIL")
                if isinstance(x, (bool, np.bool_))
                else (f"{x:.4g}" if isinstance(x, float) else str(x))
            )
        )

    cells = [[fmt(v) for v in row] for row in table.itertuples(index=False)]
    tab = ax.table(cellText=cells, colLabels=list(table.columns), loc="center", cellLoc="left")
    tab.auto_set_font_size(False)
    tab.set_fontsize(7)
    tab.auto_set_column_width(list(range(len(table.columns))))
    ax.set_title("Table 2: constraints, Storm's values for the policy and the mask's worst case", fontsize=9)
    return ax


def pareto_front(sweep: pd.DataFrame, storm_points: pd.DataFrame | None = None, ax=None, chosen: float | None = None):
    """Energy against risk: the synthesis sweep under C1 (each point has a policy) and, where
    given, Storm's Pareto points (which Storm computes without C1)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 3.4))
    ok = sweep[sweep.feasible]
    ax.plot(
        ok.risk, ok.energy, marker="o", markersize=3.5, color="#1f77b4", label="synthesis sweep (C1, C2 on every run)"
    )
    if "relaxation" in ok:
        ax.plot(ok.risk, ok.relaxation, linestyle=":", color="#1f77b4", label="C2 in expectation only")
    if storm_points is not None and len(storm_points):
        sp_ = storm_points.sort_values("risk")
        ax.plot(
            sp_.risk,
            sp_.energy,
            marker="s",
            markersize=3,
            linestyle="--",
            color="#7f7f7f",
            label="Storm Pareto (no C1)",
        )
    if chosen is not None and len(ok):
        row = ok.iloc[int(np.argmin(np.abs(ok.c3.to_numpy() - chosen)))]
        ax.plot(
            [row.risk], [row.energy], marker="*", markersize=12, color="#ff7f0e", label=f"chosen (C3 = {row.c3:.3g})"
        )
    ax.set_xlabel("expected joint risk")
    ax.set_ylabel("expected energy")
    ax.legend(fontsize=7)
    ax.set_title("Pareto front: energy against risk")
    return ax


def _plain_log(axis) -> None:
    """Log ticks at 1, 10, 100 ... labelled as plain numbers (1,000, not 10^3)."""
    axis.set_major_locator(LogLocator(base=10))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}" if v >= 1 else f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def figure_scaling(table: pd.DataFrame, axes=None, source: str | None = None):
    """States and stage-2 seconds against the problem's size (robots x rooms), per path, on log
    axes. ``table`` has ``path``, ``robots``, ``rooms``, ``states`` and ``stage2_s`` (NaN where a
    path did not run); compositional states are the sum of the robots' sub-models. ``source``,
    if given, says under the time panel's title where the times were measured.

    Points are not joined: neighbouring sizes are different plants (3 x 6 and 2 x 10), not one
    series. Each point is labelled ``robots x rooms``."""
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(8.6, 3.6), layout="constrained")
    t = table.assign(size=table.robots * table.rooms)
    for ax, column, label in [(axes[0], "states", "states"), (axes[1], "stage2_s", "stage 2 (s)")]:
        for path, g in t.groupby("path", sort=False):
            g = g[g[column].notna()].sort_values("size") if column in g else g.iloc[:0]
            if len(g):
                # the dd engine's points are hollow: on 3 x 6 it builds the joint model the sparse one solves
                hollow = {"markerfacecolor": "none", "markersize": 9} if path == "symbolic (dd)" else {}
                ax.plot(g["size"], g[column], "o", color=PATH_COLOURS.get(path), label=path, **hollow)
                for _, r in g.iterrows():
                    ax.annotate(
                        f"{int(r.robots)}x{int(r.rooms)}",
                        (r["size"], r[column]),
                        xytext=(4, 2),
                        textcoords="offset points",
                        fontsize=6,
                        color=PATH_COLOURS.get(path),
                    )
        ax.set_xscale("log")
        ax.set_yscale("log")
        _plain_log(ax.yaxis)
        ax.xaxis.set_major_locator(FixedLocator([10, 20, 50, 100, 200, 500, 1000, 2000]))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlim(min(9, t["size"].min() / 1.3), max(300, t["size"].max() * 1.6))  # every plant, its label too
        ax.set_xlabel("robots x rooms")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, loc="lower right")
    axes[0].set_title("Model size")
    axes[1].set_title("Stage 2 time, masks checked by Storm" + (f"\n{source}" if source else ""))
    return axes


def figure_work_split(reports: dict[str, dict], axes=None):
    """Each robot's share of the patrol on the compositional path: visits it makes (bars) and its
    battery on every run against C2's budget (dots). ``reports`` maps a title to a compositional
    ``report.json``."""
    if axes is None:
        _, axes = plt.subplots(1, len(reports), figsize=(4.4 * len(reports), 3.4), squeeze=False, layout="constrained")
        axes = axes[0]
    for ax, (title, rep) in zip(axes, reports.items()):
        robots = rep["robots"]
        ids = [r["robot"] for r in robots]
        visits = [sum(r["quota"].values()) for r in robots]
        ax.bar(ids, visits, color=COLOURS["constrained"], alpha=0.6, label="visits made")
        ax.set_xlabel("robot")
        ax.set_ylabel("visits")
        ax.set_xticks(range(1, rep["team"] + 1))
        ax.set_xlim(0.4, rep["team"] + 0.6)  # an idle robot keeps its (empty) place
        ax.set_ylim(0, max(visits, default=1) * 1.45)  # headroom for the legend
        ax2 = ax.twinx()
        ax2.plot(ids, [r["energy_per_run"] for r in robots], "o", color="black", label="battery, every run")
        _bound(ax2, rep["bounds"]["energy_budget"], "C2's budget")
        ax2.set_ylim(0, rep["bounds"]["energy_budget"] * 1.45)
        ax2.set_ylabel("battery used")
        ax.set_title(f"{title}: {rep['working_robots']} of {rep['team']} robots at work", fontsize=8)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=6.5, loc="upper center", ncol=3)
    return axes
