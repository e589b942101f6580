"""A robot's share sub-model handed to Storm as a sparse matrix, without PRISM text: the fast
path that column generation prices shares on.

Storm's route from PRISM text costs 15 to 20 ms a model whatever its size (parsing, then the
explicit builder's set-up), and the sub-models that column generation prices are small (tens
to a few thousand states), so on the 24-room plant that fixed cost was most of stage 2. Here the
state space of :func:`~assured_marl.abstraction.prism.to_prism`'s text for one robot that may
pass through rooms (``domain.pass_through``) is explored in Python, from the very commands the
text is written from (:func:`~assured_marl.abstraction.prism._commands`), and Storm gets the
transition matrix, the labels and the reward vectors. Storm still computes every value.

It prices; it guarantees nothing on its own. A share the assignment delivers is rebuilt from
its PRISM text, the priced plan is carried over to that model state by state
(:func:`plan_on`), and Storm's values of it there must equal the priced ones
(:func:`assured_marl.synthesis.composition._part` refuses otherwise). Tests compare the two
models' values on hand-sized shares.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import stormpy

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, with_rewards
from assured_marl.abstraction.prism import _commands, _hall_index, _num, actions
from assured_marl.domain import Domain

DS = stormpy.datastructures

Key = int
"""A state as one integer: the visit counters in mixed radix (room ``k`` counts in steps of its
stride, up to its quota), then the room, the entry hallway's index (0 outside a radioactive
room) and the failed flag. Python hashes and compares one int far faster than a tuple."""


def supports(domain: Domain) -> bool:
    """Whether ``domain`` is a sub-model this module builds: one robot with a share that may
    pass through rooms (the column-generation path); every other model goes through PRISM."""
    return domain.robots == 1 and domain.quota is not None and domain.pass_through


@dataclass(frozen=True)
class _Layout:
    """How a :data:`Key` packs a state (see there)."""

    rooms: int  # largest room id + 1
    entries: int  # hallways into radioactive rooms + 1
    strides: tuple[int, ...]  # per room, in ``domain.room_ids`` order
    quota: tuple[int, ...]

    def key(self, counters: int, room: int, entry: int, failed: bool) -> Key:
        return ((counters * self.rooms + room) * self.entries + entry) * 2 + failed

    def split(self, key: Key) -> tuple[int, int, int, bool]:
        """``(counters, room, entry, failed)`` of ``key``."""
        rest, failed = divmod(key, 2)
        rest, entry = divmod(rest, self.entries)
        counters, room = divmod(rest, self.rooms)
        return counters, room, entry, bool(failed)

    def counter(self, counters: int, k: int) -> int:
        return counters // self.strides[k] % (self.quota[k] + 1)


@dataclass
class DirectAMDP(AMDP):
    """An :class:`~assured_marl.abstraction.model.AMDP` built here: no PRISM program; each
    state's :data:`Key` and each choice's action label kept on the Python side."""

    keys: list[Key] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    layout: _Layout | None = None

    rewards: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def choice_labels(self) -> list[str]:
        return self.labels

    def reward_vector(self, name: str) -> np.ndarray:
        """The reward of each choice, as handed to Storm (kept here: reading it back costs more)."""
        return self.rewards[name].copy() if name in self.rewards else super().reward_vector(name)

    def valuation(self, s: int) -> dict[str, int]:
        """The PRISM variables of state ``s`` as :class:`AMDP` names them (booleans as 0/1)."""
        counters, room, entry, failed = self.layout.split(self.keys[s])
        out = {vocab.robot_var(1): room, vocab.FAILED: int(failed)}
        out.update({vocab.visits_var(k): self.layout.counter(counters, i) for i, k in enumerate(self.domain.room_ids)})
        if self.domain.radioactive:
            out[vocab.entry_var(1)] = entry
        return out

    @cached_property
    def variables(self) -> dict[str, np.ndarray]:
        """Each variable's value in every state, in sorted order of names (as :class:`AMDP`)."""
        rows = [self.valuation(s) for s in range(len(self.keys))]
        return {k: np.array([r[k] for r in rows], dtype=np.int64) for k in sorted(rows[0])}

    @property
    def boolean_variables(self) -> frozenset[str]:
        return frozenset({vocab.FAILED})


@dataclass(frozen=True)
class _Steps:
    """The robot's commands (:func:`~assured_marl.abstraction.prism._commands`) as arrays, one
    entry per command, and ``by_room[r]``: room ``r``'s commands in the text's order, padded
    with -1."""

    label: np.ndarray  # object: the action label
    entry: np.ndarray  # the entry hallway it needs (leaving a radioactive room), -1: any
    dst: np.ndarray
    stride: np.ndarray  # the destination's counter step
    cap: np.ndarray  # the destination's quota: its counter stops there
    new_entry: np.ndarray  # the entry variable after the move, -1: unchanged
    p_fail: np.ndarray
    p_ok: np.ndarray  # 1 - p_fail, rounded once from the exact fraction, as Storm reads the text
    fail_reward: np.ndarray  # p_fail as the text's ``fail`` reward writes it (a decimal)
    energy: np.ndarray
    risk: np.ndarray
    by_room: np.ndarray


def _steps(domain: Domain, layout: _Layout) -> _Steps:
    slot = {k: i for i, k in enumerate(domain.room_ids)}
    rad = frozenset(domain.radioactive)
    cmds = _commands(domain, 1)
    cols: dict[str, list] = {f: [] for f in _Steps.__dataclass_fields__ if f != "by_room"}
    rooms: dict[int, list[int]] = {}
    for i, c in enumerate(cmds):
        m = c.move
        k = slot[m.dst]
        rooms.setdefault(m.src, []).append(i)
        cols["label"].append(c.label)
        cols["entry"].append(_hall_index(domain, c.entry) if c.entry else -1)
        cols["dst"].append(m.dst)
        cols["stride"].append(layout.strides[k])
        cols["cap"].append(layout.quota[k])
        cols["new_entry"].append(_hall_index(domain, m.via) if m.dst in rad else (0 if m.src in rad else -1))
        cols["p_fail"].append(float(c.p_fail))
        cols["p_ok"].append(float(1 - c.p_fail))
        cols["energy"].append(_as_storm_reads(m.energy))
        cols["risk"].append(_as_storm_reads(domain.exposure(m.src, c.entry, m.via).risk) if c.entry else 0.0)
        cols["fail_reward"].append(_as_storm_reads(float(c.p_fail)))
    by_room = np.full((layout.rooms, max(map(len, rooms.values()), default=1)), -1, dtype=np.int64)
    for r, idx in rooms.items():
        by_room[r, : len(idx)] = idx
    arrays = {f: np.array(v, dtype=object if f == "label" else None) for f, v in cols.items()}
    return _Steps(**arrays, by_room=by_room)


def _as_storm_reads(x: float) -> float:
    """A reward as Storm reads the PRISM text's decimal: a rational, then a double, which is not
    always the nearest double (``2.297`` becomes ``2.2969999999999997``). Energies then equal
    Storm's to the bit; some risk and fault rewards still differ by a unit in the last place
    (Storm's reward arithmetic is its own), which moves plan values by about 1e-16."""
    return float(stormpy.Rational(_num(x)))


def _strides(quota: list[int]) -> tuple[int, ...]:
    out, stride = [], 1
    for q in quota:
        out.append(stride)
        stride *= q + 1
    return tuple(out)


def _moves(keys: np.ndarray, layout: _Layout, steps: _Steps, full: int, rad: np.ndarray):
    """Every enabled command of every state in ``keys``: the state's position in ``keys``, the
    command, and the keys it leads to on success and on failure, ordered by state and then by
    command (the order Storm's builder gives the choices)."""
    rest, failed = np.divmod(keys, 2)
    rest, entry = np.divmod(rest, layout.entries)
    counters, room = np.divmod(rest, layout.rooms)
    live = np.flatnonzero(~(failed.astype(bool) | ((counters == full) & ~rad[room])))
    cmd = steps.by_room[room[live]]
    need = steps.entry[np.maximum(cmd, 0)]
    ok = (cmd >= 0) & ((need < 0) | (need == entry[live, None]))
    i, j = np.nonzero(ok)  # row-major: by state, then by command
    state, c = live[i], cmd[i, j]
    cnt = counters[state]
    moved = cnt + steps.stride[c] * (cnt // steps.stride[c] % (steps.cap[c] + 1) < steps.cap[c])
    new_entry = np.where(steps.new_entry[c] < 0, entry[state], steps.new_entry[c])
    success = ((moved * layout.rooms + steps.dst[c]) * layout.entries + new_entry) * 2
    return state, c, success, keys[state] | 1


def _reachable(start: int, layout: _Layout, steps: _Steps, full: int, rad: np.ndarray) -> np.ndarray:
    """The keys reachable from ``start``, in the order Storm's builder numbers the states:
    breadth first, each state's successors in the order of its commands and, within a
    command, of its updates as the text writes them (the failure first). The same order gives the
    very matrix of Storm's build of the text, so Storm's solvers add up the same numbers in the
    same order (values still differ in the last bit where a reward does, see :func:`_as_storm_reads`)."""
    seen = {start}
    order = [start]
    frontier = np.array([start], dtype=np.int64)
    while frontier.size:
        _, c, success, failure = _moves(frontier, layout, steps, full, rad)
        # a branch of probability 0 (a move that fails for certain succeeds never) is not one
        branches = np.stack(
            [np.where(steps.p_fail[c] > 0, failure, -1), np.where(steps.p_ok[c] > 0, success, -1)], axis=1
        ).ravel()
        branches = branches[branches >= 0]
        keys, first = np.unique(branches, return_index=True)
        found = [k for k in keys[np.argsort(first)].tolist() if k not in seen]
        seen.update(found)
        order += found
        frontier = np.array(found, dtype=np.int64)
    return np.array(order, dtype=np.int64)


def build_share_amdp(domain: Domain) -> DirectAMDP:
    """The sub-model of ``domain`` (see :func:`supports`): its reachable states, then every
    state's choices, as Storm's builder orders them.

    Raises:
        ValueError: for a domain that :func:`supports` refuses.
    """
    if not supports(domain):
        raise ValueError(f"{domain.source}: the direct build takes one robot's pass-through share only")
    t0 = time.perf_counter()
    quota = tuple(domain.visits_of(k) for k in domain.room_ids)
    layout = _Layout(max(domain.room_ids) + 1, len(domain.hallways) + 1, _strides(list(quota)), quota)
    full = sum(s * q for s, q in zip(layout.strides, quota))  # every counter at its quota
    rad = np.zeros(layout.rooms, dtype=bool)
    rad[list(domain.radioactive)] = True
    steps = _steps(domain, layout)
    start = layout.key(0, domain.start, 0, False)

    keys = _reachable(start, layout, steps, full, rad)
    n = len(keys)
    state, c, success, failure = _moves(keys, layout, steps, full, rad)
    enabled = np.bincount(state, minlength=n)
    loops = np.flatnonzero(enabled == 0)  # done states: one unlabelled self-loop each
    per_state = np.maximum(enabled, 1)
    groups = np.concatenate([[0], np.cumsum(per_state)])
    n_choices = int(groups[-1])
    row = groups[state] + (np.arange(len(state)) - np.concatenate([[0], np.cumsum(enabled)])[state])
    risky, sure = steps.p_fail[c] > 0, steps.p_ok[c] > 0
    entries_row = np.concatenate([row[sure], row[risky], groups[loops]])
    by_key = np.argsort(keys)

    def index(k: np.ndarray) -> np.ndarray:
        return by_key[np.searchsorted(keys, k, sorter=by_key)]

    entries_col = np.concatenate([index(success[sure]), index(failure[risky]), loops])
    entries_val = np.concatenate([steps.p_ok[c][sure], steps.p_fail[c][risky], np.ones(len(loops))])
    order = np.lexsort((entries_col, entries_row))
    builder = DS.SparseMatrixBuilder[float](
        rows=n_choices, columns=n, entries=len(order), force_dimensions=True, has_custom_row_grouping=True, row_groups=n
    )
    builder.add_next_values(
        entries_row[order].tolist(), entries_col[order].tolist(), entries_val[order].tolist(), groups[:-1].tolist()
    )
    labels = np.full(n_choices, "", dtype=object)
    labels[row] = steps.label[c]
    per_choice = {}
    for name in ("energy", "risk", "fail_reward"):
        per_choice[name] = np.zeros(n_choices)
        per_choice[name][row] = getattr(steps, name)[c]
    energy, risk = per_choice["energy"], per_choice["risk"]
    rewards = {
        vocab.ENERGY: energy,
        vocab.energy_reward(1): energy,
        vocab.RISK: risk,
        vocab.risk_reward(1): risk,
        vocab.FAIL: per_choice["fail_reward"],
    }

    counters, room = np.divmod(keys // 2 // layout.entries, layout.rooms)
    finished = np.flatnonzero((counters == full) & ~rad[room])
    failed = np.flatnonzero(keys % 2 == 1)
    labeling = stormpy.models.StateLabeling(n)
    marks = {"init": [0], vocab.FINISHED: finished, vocab.FAILED: failed}
    marks[vocab.DONE] = np.union1d(finished, failed)
    for name, where in marks.items():
        labeling.add_label(name)
        labeling.set_states(name, DS.BitVector(n, np.asarray(where, dtype=np.int64).tolist()))
    as_lists = {id(v): v.tolist() for v in {id(v): v for v in rewards.values()}.values()}  # the robot's are the team's
    model = with_rewards(builder.build(), labeling, {k: as_lists[id(v)] for k, v in rewards.items()})
    return DirectAMDP(
        domain,
        "",
        None,
        model,
        time.perf_counter() - t0,
        actions(domain),
        keys=keys.tolist(),
        labels=labels.tolist(),
        layout=layout,
        rewards=rewards,
    )


def plan_on(direct: DirectAMDP, plan: np.ndarray, amdp: AMDP) -> np.ndarray:
    """``plan`` (a choice per state of ``direct``) as the same choices of ``amdp``, the model
    Storm built from the share's PRISM text: each state found by its valuation, each choice by
    its action label.

    Raises:
        RuntimeError: when the two models do not have the same states and labelled choices (a
            bug in this module, never a user's error).
    """
    if amdp.model.nr_states != direct.model.nr_states:
        raise RuntimeError(
            f"direct build of {direct.domain.name}: {direct.model.nr_states} states, Storm's build of its PRISM text "
            f"{amdp.model.nr_states}"
        )
    groups, labels = amdp.row_groups, amdp.choice_labels
    out = np.full(amdp.model.nr_states, -1, dtype=np.int64)
    for s, c in enumerate(plan):
        p = amdp.find_state(direct.valuation(s))
        match = None if p is None else [k for k in range(groups[p], groups[p + 1]) if labels[k] == direct.labels[c]]
        if not match or out[p] >= 0:
            raise RuntimeError(
                f"direct build of {direct.domain.name}: state {direct.valuation(s)} or its choice "
                f"{direct.labels[c]!r} has no counterpart in Storm's build of its PRISM text"
            )
        out[p] = match[0]
    return out
