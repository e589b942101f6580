"""Certify what was learned: a learned greedy policy, checked by Storm on the AMDP.

A greedy joint policy is itself a mask: in each abstract state, each robot may take its greedy
action. A learner does not see the abstract state but its own observation (room, entry hallway,
"needs visits" flags, the most idle room needing visits), and an abstract state can come with
several observations: the most idle room depends on timing, and a robot still travelling has
not yet made the visit its committed move counts. So a robot's allowed set in an abstract state
is its greedy action under *every* observation that state can come with, and every action tied
for the best (ties are broken at random). Storm's worst case over that mask covers everything
the simulator decides (timing, which robot moves next), so it certifies the learned policy on
the AMDP: for every seed, which of C1-C3 hold and by how much.
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Iterator
from functools import cached_property
from itertools import product
from pathlib import Path

import numpy as np
import pandas as pd

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.domain import Domain
from assured_marl.learning.analysis import clopper_pearson, mean_interval
from assured_marl.learning.env import PatrolEnv
from assured_marl.learning.mask_table import MaskTable
from assured_marl.learning.shield import coverage_share, shield_choice
from assured_marl.output_set import certificates_path as certificates_path  # its old home
from assured_marl.output_set import policies_folder
from assured_marl.synthesis.mask_checks import MaskFileError, check_mask
from assured_marl.synthesis.masks import MaskError, mask_from_json
from assured_marl.synthesis.verification import worst_case
from assured_marl.workers import capped_workers, stop_workers, worker_pool


def observations(domain: Domain, valuation: dict[str, int], i: int) -> list[tuple]:
    """Every observation robot ``i`` (from 0) can have when it decides in an abstract state.

    Two things the abstract state does not fix: another robot may still be travelling into its
    room (its committed visit is not made yet), and which room is most idle depends on timing.
    Only rooms never visited are sure to be the most idle (they have waited since the start, and
    ties go to the lowest id); otherwise any room that needs visits may be.
    """
    V = domain.visits
    rooms = domain.room_ids
    rad = set(domain.radioactive)
    room = valuation[vocab.robot_var(i + 1)]
    entry = valuation.get(vocab.entry_var(i + 1), 0) if room in rad else 0
    visits = {k: valuation.get(vocab.visits_var(k), V) for k in rooms}
    others = {valuation[vocab.robot_var(j + 1)] for j in range(domain.robots) if j != i}
    unsure = sorted(k for k in others if visits[k] == V)  # the in-flight visit may be the last one
    maybe_new = {k for k in others if visits[k] == 1}  # the in-flight visit may be the first one
    never = [k for k in rooms if visits[k] == 0]
    out = []
    for flips in product(*[(0, 1)] * len(unsure)):
        flags = {k: int(visits[k] < V) for k in rooms}
        for k, f in zip(unsure, flips):
            flags[k] = max(flags[k], f)
        needed = [k for k in rooms if flags[k]]
        if never or maybe_new:
            first = min(never) if never else None
            idle = {first} if first is not None else set()
            idle |= {k for k in maybe_new if first is None or k < first}
            idle = sorted(k for k in idle if flags[k]) or needed
        else:
            idle = needed
        out += [(room, entry, *(flags[k] for k in rooms), m + 1) for m in idle] or [
            (room, entry, *(flags[k] for k in rooms), 0)
        ]
    return out


def _greedy_set(q: dict, obs: tuple, allowed: tuple[int, ...]) -> set[int]:
    values = q.get(obs)
    if values is None:
        return set(allowed)  # never seen: every allowed action ties at 0
    v = values.tolist()
    top = max(v[a] for a in allowed)
    return {a for a in allowed if v[a] == top}


def _choice(
    q: dict,
    seen: tuple[tuple, ...],
    candidates: tuple[int, ...],
    physical: tuple[int, ...],
    shield: bool,
    moves,
    i: int,
) -> tuple[set[str], int]:
    """The labels robot ``i`` may take where it can see any of ``seen``, and how many of those
    observations its table holds."""
    if shield:
        physical_moves = np.array(physical, dtype=np.int64)
        inside = np.array(candidates, dtype=np.int64)
        chosen = set().union(*(shield_choice(q, o, inside, physical_moves) for o in seen))
    else:
        chosen = set().union(*(_greedy_set(q, o, candidates) for o in seen))
    return {vocab.action_label(moves[a - 1].stem, i + 1) for a in chosen}, sum(o in q for o in seen)


class _StateViews:
    """What the walk reads of an AMDP state, kept across the policies certified on one AMDP:
    its valuation, its PRISM valuation and each robot's possible observations. A policy's walk
    only adds what its tables choose."""

    def __init__(self, amdp: AMDP):
        self.amdp = amdp
        self._states: dict[int, tuple[dict, dict]] = {}
        self._observations: dict[tuple[int, int], tuple[tuple, ...]] = {}

    @cached_property
    def graph(self) -> tuple[list[int], list[int], list[bool], list[bool]]:
        """The AMDP's transitions as Python lists (each choice's successors are
        ``successors[indptr[c]:indptr[c + 1]]``), and which states are done and failed."""
        P = self.amdp.matrix.tocsr()
        done, failed = (self.amdp.state_mask(x).tolist() for x in (vocab.DONE, vocab.FAILED))
        return P.indptr.tolist(), P.indices.tolist(), done, failed

    def valuations(self, s: int) -> tuple[dict, dict]:
        """State ``s``'s valuation (with ``failed``, which Storm drops where no move can fail)
        and its PRISM valuation."""
        views = self._states.get(s)
        if views is None:
            views = self._states[s] = ({vocab.FAILED: 0, **self.amdp.valuation(s)}, self.amdp.prism_valuation(s))
        return views

    def observations(self, s: int, i: int) -> tuple[tuple, ...]:
        """:func:`observations` of robot ``i`` in state ``s``."""
        seen = self._observations.get((s, i))
        if seen is None:
            seen = self._observations[(s, i)] = tuple(observations(self.amdp.domain, self.valuations(s)[0], i))
        return seen


def greedy_mask(
    amdp: AMDP, tables: list[dict], mask: dict | None = None, *, shield: bool = False, coverage: dict | None = None
) -> dict:
    """The mask of a greedy joint policy: one Q-table per robot (observation -> values per
    action), inside ``mask`` if the learners were constrained. Lists every state the policy can
    reach in the AMDP, in the ``mask.json`` format.

    With ``shield``, the tables are an unconstrained learner's and ``mask`` is the post-shield
    (:func:`~assured_marl.learning.shield.shield_choice`). ``coverage``, if given, gathers the
    counts of :func:`~assured_marl.learning.shield.coverage_share`."""
    _joint_only(mask)
    d = amdp.domain
    env = PatrolEnv(d, MaskTable(d, mask) if mask is not None else None)
    return _walk(amdp, env, tables, shield=shield, coverage=coverage)


def _joint_only(mask: dict | None) -> None:
    """Refuse a compositional mask: the walk looks rows up by the joint AMDP's state, and a
    learner inside per-robot masks observes its own work order, which the walk does not model,
    so no certificate here would be of the policy that ran."""
    if mask is not None and mask.get("mode") == "composition":
        raise ValueError(
            "mask: certifying learned tables needs a joint mask; learners inside per-robot "
            "(compositional) masks are not certified here (got mode 'composition')"
        )


def _walk(
    amdp: AMDP,
    env: PatrolEnv,
    tables: list[dict],
    *,
    shield: bool,
    coverage: dict | None,
    views: _StateViews | None = None,
    picked: list[tuple[int, list[int]]] | None = None,
) -> dict:
    """:func:`greedy_mask` inside ``env``'s mask table (None: every physical move); ``views``
    may carry what earlier walks on the same AMDP read of its states, and ``picked``, if given,
    gathers each listed state's index and allowed choices, the same mask without its JSON."""
    d = amdp.domain
    views = views or _StateViews(amdp)
    table = env.mask
    labels = amdp.choice_labels
    groups = amdp.row_groups
    indptr, successors, done, failed = views.graph
    s0 = amdp.initial_state
    seen, todo, rows = {s0}, deque([s0]), []
    chosen_at: dict[tuple, tuple[set[str], int]] = {}
    while todo:
        s = todo.popleft()
        if done[s]:
            continue
        val, prism_val = views.valuations(s)
        row = table.table.get(tuple(val[k] for k in env._order)) if table is not None else None
        allowed_labels = set()
        for i in range(d.robots):
            physical = env._from[val[vocab.robot_var(i + 1)]]
            candidates = row.get(i + 1, ()) if row is not None else physical
            if not candidates:
                continue
            seen_here = views.observations(s, i)
            # many states show a robot the same observations: its choice there is worked out once
            choice = chosen_at.get((i, candidates, seen_here))
            if choice is None:
                choice = chosen_at[(i, candidates, seen_here)] = _choice(
                    tables[i], seen_here, candidates, physical, shield, env.moves, i
                )
            if coverage is not None:
                met = choice[1]
                coverage["decisions"] = coverage.get("decisions", 0) + 1
                coverage["covered"] = coverage.get("covered", 0) + (met == len(seen_here))
                coverage["observations"] = coverage.get("observations", 0) + len(seen_here)
                coverage["seen"] = coverage.get("seen", 0) + met
            allowed_labels |= choice[0]
        here = [c for c in range(groups[s], groups[s + 1]) if labels[c] in allowed_labels]
        rows.append({"state": dict(prism_val), "allowed": [labels[c] for c in here]})
        if picked is not None:
            picked.append((s, here))
        for c in here:
            for t in successors[indptr[c] : indptr[c + 1]]:
                if t not in seen and not failed[t]:
                    seen.add(t)
                    todo.append(t)
    return {"domain": d.name, "mode": "learned", "states": rows}


def certify_mask(amdp: AMDP, data: dict, source: str = "<policy>") -> dict:
    """Storm's worst case of a learned policy's mask, and which of C1-C3 hold."""
    return _certificate(amdp, mask_from_json(amdp, data, source).allowed)


def _picked_choices(amdp: AMDP, picked: list[tuple[int, list[int]]], source: str) -> np.ndarray:
    """The choices a walk's ``picked`` allows, as :func:`mask_from_json` reads its JSON: states
    it does not list are unrestricted, and a listed state without a choice is refused alike."""
    allowed = np.ones(amdp.model.nr_choices, dtype=bool)
    groups = amdp.row_groups
    for j, (s, here) in enumerate(picked):
        if not here:
            raise MaskError(f"{source}: states[{j}].allowed: empty (got [])")
        allowed[groups[s] : groups[s + 1]] = False
        allowed[here] = True
    return allowed


def _certificate(amdp: AMDP, allowed: np.ndarray) -> dict:
    worst = worst_case(amdp, allowed)
    meets = worst.meets(amdp.domain)
    row = {"P(finished)": worst.finished, "risk": worst.risk}
    row.update({f"battery_robot_{i + 1}": e for i, e in enumerate(worst.energy_per_run)})
    row["C1"] = meets["C1"]
    row["C2"] = all(v for k, v in meets.items() if k.startswith("C2"))
    row["C3"] = meets["C3"]
    row["certified"] = all(meets.values())
    return row


def monte_carlo(evaluation: pd.DataFrame, condition: str, seed: int) -> dict:
    """The same seed's greedy evaluation in the simulator: 95 % intervals beside Storm's values."""
    g = evaluation[(evaluation.condition == condition) & (evaluation.seed == seed)]
    if g.empty:
        return {}
    lo, hi = clopper_pearson(int(g.c1_ok.sum()), len(g))
    r, rlo, rhi = mean_interval(g.joint_risk)
    return {
        "simulated episodes": len(g),
        "simulated P(finished)": g.c1_ok.mean(),
        "simulated P(finished) 95% low": lo,
        "simulated P(finished) 95% high": hi,
        "simulated risk": r,
        "simulated risk 95% low": rlo,
        "simulated risk 95% high": rhi,
    }


_FORKED: dict = {}
"""What forked workers inherit instead of receiving it pickled: the AMDP (Storm's model cannot be
pickled), one simulator per mask, built once in the parent, and the walks' state views."""


def _in_workers(fn, jobs: list, workers: int | None, amdp: AMDP, masks: list[dict | None]) -> Iterator:
    """``fn(job)`` for each job, in order, ``workers`` at a time (None: one per CPU) in forked
    processes on Linux, one after another elsewhere; ``fn`` finds the AMDP and the simulator of
    mask ``k`` in :data:`_FORKED`. An error or Ctrl-C ends the workers at once."""
    d = amdp.domain
    amdp.matrix  # noqa: B018 -- built once here, so that every forked worker inherits it
    _FORKED.update(
        amdp=amdp,
        envs=[PatrolEnv(d, MaskTable(d, m) if m is not None else None) for m in masks],
        views=_StateViews(amdp),  # each worker fills its own copy
    )
    try:
        workers = min(capped_workers(workers, "workers"), len(jobs))
        if workers > 1 and sys.platform.startswith("linux"):  # fork is not safe on macOS
            pool = worker_pool(workers, context="fork")
            try:
                yield from pool.map(fn, jobs)
            except BaseException:
                stop_workers(pool)
                raise
            pool.shutdown()
        else:
            yield from map(fn, jobs)
    finally:
        _FORKED.clear()


def _greedy_one(job: tuple) -> dict:
    q, k, shield = job
    return _walk(_FORKED["amdp"], _FORKED["envs"][k], q, shield=shield, coverage=None, views=_FORKED["views"])


def greedy_masks(
    amdp: AMDP, jobs: list[tuple[list[dict], dict | None, bool]], workers: int | None = 1
) -> Iterator[dict]:
    """:func:`greedy_mask` of each ``(tables, mask, shield)``, in order, ``workers`` at a time
    (forked processes that inherit the AMDP): the same masks as one at a time, each yielded as it
    is ready, so that a caller writing them holds few at once."""
    masks: list[dict | None] = []
    for _, m, _ in jobs:
        _joint_only(m)
        if not any(m is x for x in masks):
            masks.append(m)
    index = [next(k for k, x in enumerate(masks) if x is m) for _, m, _ in jobs]
    yield from _in_workers(_greedy_one, [(q, k, sh) for (q, _, sh), k in zip(jobs, index)], workers, amdp, masks)


def _certify_one(job: tuple) -> dict:
    """One certificate row (without its Monte Carlo columns): walk, then Storm's worst case."""
    name, seed, q, shield = job
    amdp = _FORKED["amdp"]
    counts: dict = {}
    envs, views, picked = _FORKED["envs"], _FORKED["views"], []
    data = _walk(amdp, envs[name != "unconstrained"], q, shield=shield, coverage=counts, views=views, picked=picked)
    return {
        "condition": name,
        "seed": seed,
        "states": len(data["states"]),
        **coverage_share(counts),
        **_certificate(amdp, _picked_choices(amdp, picked, f"{name}_seed{seed}")),
    }


def certify_tables(
    amdp: AMDP, tables: dict, mask: dict | None, evaluation: pd.DataFrame | None = None, *, workers: int | None = 1
) -> pd.DataFrame:
    """Certificates of learned Q-tables straight from :func:`~assured_marl.learning.experiments.run_experiment`
    (``keep_tables=True``), without files: one row per condition and seed, as in
    :func:`certify_results`, with each policy's coverage, and, for each unconstrained policy when
    there is a mask, a ``shielded`` row: the same tables behind the mask as a post-shield.

    ``workers`` > 1 (None: one per CPU) certifies that many policies at a time in forked
    processes (Linux), which inherit the AMDP; the rows are the same as with one."""
    _joint_only(mask)
    jobs = []
    for (condition, seed), q in sorted(tables.items(), key=lambda kv: (kv[0][0] != "constrained", kv[0][1])):
        jobs.append((condition, seed, q, False))
        if condition == "unconstrained" and mask:
            jobs.append(("shielded", seed, q, True))
    rows = list(_in_workers(_certify_one, jobs, workers, amdp, [None, mask]))
    if evaluation is not None:
        for row in rows:
            row.update(monte_carlo(evaluation, row["condition"], row["seed"]))
    return pd.DataFrame(rows)


EVALUATION_COLUMNS = ("condition", "seed", "c1_ok", "joint_risk")
"""The columns of an evaluation CSV that :func:`monte_carlo` reads."""


def read_evaluation(path: Path) -> pd.DataFrame:
    """An evaluation CSV written by ``learn`` (``<results>_evaluation.csv``), checked: anything
    else is a one-line :class:`MaskError` naming the file and what is wrong."""
    try:
        if not path.is_file():
            raise MaskError(f"{path}: evaluation: not a regular file")
        df = pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError, pd.errors.ParserError) as exc:
        raise MaskError(f"{path}: evaluation: not a CSV of learn ({str(exc).strip().splitlines()[0][:100]})") from None
    missing = [c for c in EVALUATION_COLUMNS if c not in df.columns]
    if missing:
        raise MaskError(f"{path}: evaluation: missing column {missing[0]!r} (an evaluation CSV written by learn)")
    bad = {
        "seed": pd.to_numeric(df.seed, errors="coerce").isna(),
        "c1_ok": ~df.c1_ok.astype(str).isin(["True", "False"]),
        "joint_risk": ~pd.to_numeric(df.joint_risk, errors="coerce").between(0, float("inf")),
    }
    for column, rows in bad.items():
        if rows.any():
            k = int(rows.to_numpy().nonzero()[0][0])
            raise MaskError(
                f"{path}: evaluation: row {k + 2}, {column}: not a value learn writes (got {str(df[column].iloc[k])[:40]!r})"
            )
    df["c1_ok"] = df["c1_ok"].astype(str).eq("True")  # a text column of the CSV, read as a flag
    df["joint_risk"] = pd.to_numeric(df.joint_risk)
    df["seed"] = pd.to_numeric(df.seed).astype(int)
    return df


def _read_policy(f: Path, domain: Domain) -> tuple[dict, str]:
    """A learned policy file, parsed and checked against ``domain`` (:class:`MaskError` if not),
    and the SHA-256 of the bytes parsed."""
    import hashlib
    import json

    raw = f.read_bytes()
    try:
        data = json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise MaskError(f"{f}: cannot read policy ({str(exc)[:100]})") from None
    try:
        check_mask(data, domain, str(f))
    except MaskFileError as exc:
        raise MaskError(str(exc)) from None
    return data, hashlib.sha256(raw).hexdigest()


def _same_bytes(f: Path, digest: str, digests: dict[str, str]) -> None:
    if digests[f.name] != digest:
        raise MaskError(f"{f}: policies: changed while certify was reading it (run certify again)")


def certify_results(domain: Domain, results: str | Path, expected_sha256: dict[str, str] | None = None) -> pd.DataFrame:
    """One row per learned policy of a results CSV: Storm's worst case, which of C1-C3 hold, and
    the Monte Carlo interval of the same seed's greedy evaluation beside it.

    Each policy is certified from the very bytes that were checked: ``expected_sha256`` (file
    name to SHA-256, as ``learn`` recorded them) or, without it, the bytes of the first read; a
    file that changes while this runs is refused."""

    folder = policies_folder(results)
    files = sorted(folder.glob("*_seed*.json")) if folder.is_dir() else []
    if not files:
        raise MaskError(f"{folder}: no learned policies (run `assured-marl learn ... -o {results}` first)")
    ev_path = Path(results).with_name(Path(results).stem + "_evaluation.csv")
    evaluation = read_evaluation(ev_path) if ev_path.exists() else pd.DataFrame(columns=list(EVALUATION_COLUMNS))
    digests = dict(expected_sha256 or {})
    for f in files:  # every file read and checked before the joint model is built: a bad one fails at once
        _, digest = _read_policy(f, domain)
        digests.setdefault(f.name, digest)
        _same_bytes(f, digest, digests)
    amdp = build_amdp(domain)
    rows = []
    for f in files:  # read again (not held: a run's policies together can be large), and checked again
        data, digest = _read_policy(f, domain)
        _same_bytes(f, digest, digests)
        condition, seed = f.stem.rsplit("_seed", 1)
        rows.append(
            {
                "condition": condition,
                "seed": int(seed),
                "states": len(data.get("states", [])),
                **certify_mask(amdp, data, str(f)),
                **monte_carlo(evaluation, condition, int(seed)),
            }
        )
    order = {"constrained": 0, "unconstrained": 1, "shielded": 2}
    return (
        pd.DataFrame(rows)
        .sort_values(["condition", "seed"], key=lambda c: c.map(order) if c.name == "condition" else c)
        .reset_index(drop=True)
    )
