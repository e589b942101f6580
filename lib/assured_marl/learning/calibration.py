"""Calibration: confidence intervals for the AMDP's probabilities, from simulator runs.

Every guarantee of stages 1 and 2 holds for the AMDP, whose numbers (faults per metre, damage
per unit of risk, Table 1's risk) are chosen. :func:`calibrate` runs the simulator with a
*logging policy* (uniformly random among the deciding robot's allowed actions: every physical
move, or those of a given mask) and counts, for every abstract move the AMDP uses, what
happened:

* each **move** ``src -> dst via h`` (pooled over robots, as the AMDP has one fault
  probability per move): traversals and navigation faults, and the battery each used;
* each **pass** through a radioactive room, keyed by its (room, entry hallway, exit hallway)
  as Table 1 is: passes without a navigation fault (the simulator draws damage only then),
  damages, the pass's risk and exposure time.

For every probability it gives a Clopper-Pearson interval, and a Student-t upper bound for the
mean risk of each pass (a mean of a positive, unbounded quantity: the bound is asymptotic).
Bonferroni splits the stated confidence over all of them, so with probability at least
``confidence`` *every* interval holds at once, which is what a robust check over all of them
needs. The battery is not estimated: the AMDP charges each move's worst case, and the
calibration reports the largest use seen against it.

Every draw comes from ``numpy.random.SeedSequence(seed)`` (episode ``k`` from its ``k``-th
child), so the same seed gives the same file.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from assured_marl.atomic import write_json
from assured_marl.domain import Domain, Move
from assured_marl.errors import CalibrationError
from assured_marl.learning.configs import CalibrationConfig
from assured_marl.learning.env import PatrolEnv

FORMAT = "assured-marl calibration 1"
"""The ``format`` field of a calibration file."""

MIN_PASSES_FOR_RISK = 2
"""Fewest passes of a Table-1 row that bound its mean risk (a t bound needs a sample variance)."""


@dataclass
class Counts:
    """Outcome counts of the abstract moves, as the simulator produced them.

    Attributes:
        traversals: Traversals of each move (by stem).
        faults: Navigation faults of each move.
        battery_max: Largest battery use of one traversal of each move.
        passes: Passes of each Table-1 row ``(room, entry, exit)`` without a navigation fault.
        damages: Damages among them.
        risk_sum: Sum of the passes' risk, and ``risk_sq`` of its squares.
        exposure_max: Longest exposure of a pass of each row.
        episodes: Episodes the counts come from.
    """

    traversals: dict[str, int] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=dict)
    battery_max: dict[str, float] = field(default_factory=dict)
    passes: dict[tuple, int] = field(default_factory=dict)
    damages: dict[tuple, int] = field(default_factory=dict)
    risk_sum: dict[tuple, float] = field(default_factory=dict)
    risk_sq: dict[tuple, float] = field(default_factory=dict)
    exposure_max: dict[tuple, float] = field(default_factory=dict)
    episodes: int = 0

    @classmethod
    def empty(cls, domain: Domain) -> "Counts":
        """Zero counts for every move and every Table-1 row of ``domain``."""
        c = cls()
        for m in domain.moves:
            c.traversals[m.stem] = c.faults[m.stem] = 0
            c.battery_max[m.stem] = 0.0
        for e in domain.exposures:
            key = (e.room, e.entry, e.exit)
            c.passes[key] = c.damages[key] = 0
            c.risk_sum[key] = c.risk_sq[key] = c.exposure_max[key] = 0.0
        return c

    def record(self, move: Move, entry: str | None, energy: float, exposure: float, risk: float, failure) -> None:
        """Count one traversal: ``entry`` is the hallway its robot entered a radioactive room by
        when the move leaves one (None otherwise); ``failure`` is the simulator's draw."""
        s = move.stem
        self.traversals[s] += 1
        self.faults[s] += failure == "fault"
        self.battery_max[s] = max(self.battery_max[s], energy)
        if entry is None or failure == "fault":
            return  # the simulator draws damage only on a pass that did not fault
        key = (move.src, entry, move.via)
        self.passes[key] += 1
        self.damages[key] += failure == "damage"
        self.risk_sum[key] += risk
        self.risk_sq[key] += risk * risk
        self.exposure_max[key] = max(self.exposure_max[key], exposure)


class RecordingEnv(PatrolEnv):
    """The simulator, counting every committed move's draw into :attr:`counts`.

    A move's outcome is drawn when it is committed; it is counted then, whether or not the
    episode lasts until it arrives, so no outcome is over- or under-represented."""

    counts: Counts

    def _commit(self, i: int, m: Move) -> None:
        entry = self.entry[i]
        super()._commit(i, m)
        _m, energy, exposure, risk, failure = self.current[i]
        leaving = m.src in self._rad and entry > 0
        self.counts.record(m, self.domain.hallways[entry - 1] if leaving else None, energy, exposure, risk, failure)


def run_logging_episodes(env: RecordingEnv, episodes: int, seed: int, *, progress: bool = False) -> Counts:
    """Run ``episodes`` episodes of the uniformly random logging policy on ``env``."""
    root = np.random.SeedSequence(seed)
    children = root.spawn(episodes)
    env.counts = Counts.empty(env.domain)
    it = range(episodes)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="calibrating", unit="episode")
    for k in it:
        seq = children[k]
        env_seed, policy_seed = (int(x) for x in seq.generate_state(2))
        rng = np.random.default_rng(policy_seed)
        obs, _ = env.reset(seed=env_seed % (2**31))
        while env.agents:
            actions = {}
            for a in env.agents:
                allowed = np.flatnonzero(obs[a]["action_mask"])
                actions[a] = int(rng.choice(allowed)) if len(allowed) > 1 else int(allowed[0])
            obs, *_ = env.step(actions)
        env.counts.episodes += 1
    return env.counts


def clopper_pearson(k: int, n: int, alpha: float) -> tuple[float, float]:
    """Two-sided Clopper-Pearson interval of a binomial probability at level ``1 - alpha``
    (``[0, 1]`` when nothing was seen)."""
    from scipy import stats

    lo = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


def mean_upper(total: float, squares: float, n: int, alpha: float) -> float | None:
    """One-sided Student-t upper bound at level ``1 - alpha/2`` of a mean from its sum and sum of
    squares (None below :data:`MIN_PASSES_FOR_RISK` samples)."""
    from scipy import stats

    if n < MIN_PASSES_FOR_RISK:
        return None
    mean = total / n
    var = max(0.0, (squares - n * mean * mean) / (n - 1))
    return mean + float(stats.t.ppf(1 - alpha / 2, n - 1)) * math.sqrt(var / n)


def intervals(domain: Domain, counts: Counts, confidence: float, config: dict | None = None) -> dict:
    """The calibration file's content: every interval, at simultaneous ``confidence``.

    The Bonferroni split is over every move's fault probability, every row's damage probability
    and every row's mean risk.
    """
    moves, rows = domain.moves, domain.exposures
    k = len(moves) + 2 * len(rows)
    alpha = (1.0 - confidence) / k
    out_moves = []
    for m in moves:
        n, f = counts.traversals[m.stem], counts.faults[m.stem]
        lo, hi = clopper_pearson(f, n, alpha)
        out_moves.append(
            {
                "move": m.stem,
                "src": m.src,
                "dst": m.dst,
                "via": m.via,
                "traversals": n,
                "faults": f,
                "fault_model": float(domain.fault_probability(m)),
                "fault_interval": [lo, hi],
                "battery_max": counts.battery_max[m.stem],
                "battery_worst_case": m.energy,
            }
        )
    out_rows = []
    for e in rows:
        key = (e.room, e.entry, e.exit)
        n, d = counts.passes[key], counts.damages[key]
        lo, hi = clopper_pearson(d, n, alpha)
        out_rows.append(
            {
                "room": e.room,
                "entry": e.entry,
                "exit": e.exit,
                "passes": n,
                "damages": d,
                "damage_model": float(domain.damage_probability(e)),
                "damage_interval": [lo, hi],
                "risk_model": e.risk,
                "risk_mean": counts.risk_sum[key] / n if n else None,
                "risk_upper": mean_upper(counts.risk_sum[key], counts.risk_sq[key], n, alpha),
                "exposure_max": counts.exposure_max[key],
                "exposure_model": e.time,
            }
        )
    seen = [mv for mv in out_moves if mv["traversals"]]
    worst = max((mv["battery_max"] / mv["battery_worst_case"] for mv in seen), default=0.0)
    return {
        "format": FORMAT,
        "domain": domain.name,
        "episodes": counts.episodes,
        "confidence": confidence,
        "intervals": k,
        "per_interval_confidence": 1.0 - alpha,
        "method": "Clopper-Pearson (faults, damage) and Student-t (mean risk), Bonferroni over every interval",
        "config": config or {},
        "battery": {
            "largest_fraction_of_worst_case": worst,
            "within_worst_case": worst <= 1.0,
        },
        "moves": out_moves,
        "passes": out_rows,
    }


def calibrate(domain: Domain, config: CalibrationConfig | None = None, *, mask=None, progress: bool = False) -> dict:
    """Run the simulator and return the calibration (see the module docstring).

    Args:
        domain: The domain; its ``simulator`` section is the world that is measured.
        config: Episodes, confidence and seed.
        mask: A mask (path, dict or MaskTable) to log inside; None logs every physical move.
        progress: Show a tqdm bar.
    """
    from assured_marl.learning.mask_table import MaskTable

    cfg = config or CalibrationConfig()
    env = RecordingEnv(domain, MaskTable.load(domain, mask) if mask is not None else None)
    counts = run_logging_episodes(env, cfg.episodes, cfg.seed, progress=progress)
    conf = {"episodes": cfg.episodes, "confidence": cfg.confidence, "seed": cfg.seed, "logging": _logging(mask)}
    return intervals(domain, counts, cfg.confidence, conf)


def _logging(mask) -> str:
    if mask is None:
        return "uniformly random over every physical move"
    return (
        f"uniformly random inside the mask {mask}"
        if isinstance(mask, (str, Path))
        else "uniformly random inside a mask"
    )


def write_calibration(path: str | Path, calibration: dict) -> Path:
    """Write a calibration file atomically."""
    return write_json(path, calibration)


# ----------------------------------------------------------------------------- reading
def _interval(src: str, where: str, value) -> tuple[float, float]:
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value)
    )
    if not ok or not 0.0 <= value[0] <= value[1] <= 1.0:
        raise CalibrationError(f"{src}: {where}: expected [lo, hi] with 0 <= lo <= hi <= 1 (got {_shown(value)})")
    return float(value[0]), float(value[1])


def _shown(value) -> str:
    text = json.dumps(value) if not isinstance(value, float) or math.isfinite(value) else repr(value)
    return text if len(text) <= 100 else text[:97] + "..."


@dataclass(frozen=True)
class Calibration:
    """A calibration read back and checked against its domain.

    Attributes:
        fault: Fault interval of each move, by stem.
        damage: Damage interval of each Table-1 row ``(room, entry, exit)``.
        risk_upper: Upper bound of each row's mean risk (None: too few passes).
        confidence: The simultaneous confidence.
        source: The file, for messages.
        data: The file's content.
    """

    fault: dict[str, tuple[float, float]]
    damage: dict[tuple, tuple[float, float]]
    risk_upper: dict[tuple, float | None]
    confidence: float
    source: str
    data: dict


def read_calibration(path: str | Path, domain: Domain) -> Calibration:
    """Read a calibration file for ``domain``; anything malformed or foreign is a one-line
    :class:`CalibrationError` naming the file, the field and the value."""
    src = str(path)
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{src}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{src}: not a JSON calibration file ({str(exc).splitlines()[0][:120]})") from None
    return check_calibration(data, domain, src)


def check_calibration(data, domain: Domain, src: str) -> Calibration:
    """A calibration's content (read from ``src``, or made in this process) checked whole
    against ``domain``, as :func:`read_calibration` checks a file."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CalibrationError(f"{src}: format: expected {FORMAT!r} (got {_shown(got)})")
    if data.get("domain") != domain.name:
        raise CalibrationError(
            f"{src}: domain: calibrated for {_shown(data.get('domain'))}, not for {domain.name!r} ({domain.source})"
        )
    conf = data.get("confidence")
    if not isinstance(conf, (int, float)) or isinstance(conf, bool) or not 0.0 < conf < 1.0:
        raise CalibrationError(f"{src}: confidence: expected a number in (0, 1) (got {_shown(conf)})")
    moves, rows = data.get("moves"), data.get("passes")
    if not isinstance(moves, list) or not isinstance(rows, list):
        raise CalibrationError(f"{src}: moves, passes: expected lists")
    fault = {}
    for j, mv in enumerate(moves):
        if not isinstance(mv, dict) or not isinstance(mv.get("move"), str):
            raise CalibrationError(f"{src}: moves[{j}].move: expected a move name (got {_shown(mv)})")
        if mv["move"] in fault:  # the last of two entries would silently win
            raise CalibrationError(f"{src}: moves[{j}].move: move listed twice (got {_shown(mv['move'])})")
        fault[mv["move"]] = _interval(src, f"moves[{j}].fault_interval", mv.get("fault_interval"))
    want = {m.stem for m in domain.moves}
    if set(fault) != want:
        extra = sorted(set(fault) ^ want)
        raise CalibrationError(f"{src}: moves: do not match the domain's moves (differ in {extra[:5]})")
    damage, risk = {}, {}
    for j, row in enumerate(rows):
        key = tuple(row.get(k) for k in ("room", "entry", "exit")) if isinstance(row, dict) else None
        if key is None or key not in {(e.room, e.entry, e.exit) for e in domain.exposures}:
            raise CalibrationError(f"{src}: passes[{j}]: not a Table-1 row of {domain.name!r} (got {_shown(key)})")
        if key in damage:
            raise CalibrationError(f"{src}: passes[{j}]: Table-1 row listed twice (got {_shown(key)})")
        damage[key] = _interval(src, f"passes[{j}].damage_interval", row.get("damage_interval"))
        up = row.get("risk_upper")
        if up is not None and (not isinstance(up, (int, float)) or isinstance(up, bool) or not 0 <= up < math.inf):
            raise CalibrationError(f"{src}: passes[{j}].risk_upper: expected a number >= 0 or null (got {_shown(up)})")
        risk[key] = None if up is None else float(up)
    if len(damage) != len(domain.exposures):
        raise CalibrationError(f"{src}: passes: {len(damage)} rows for the domain's {len(domain.exposures)}")
    return Calibration(fault, damage, risk, float(conf), src, data)
