"""Storm checks of policies (the DTMC a policy induces) and of masks (the worst case over every
scheduler that stays inside).

"On every run" readings use :func:`worst_run_mdp`: each probabilistic branch of the model becomes
a choice of its own, so ``Rmax`` over it is the largest total reward of any single run, not an
expectation. Failure branches only end a run early, so they never raise that maximum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import stormpy
from scipy.sparse.csgraph import breadth_first_order

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, action_rewards, row_groups, sparse_matrix, with_rewards
from assured_marl.vocabulary import energy_rewards, meets

DS = stormpy.datastructures
MD = stormpy.models


def bitvector(mask: np.ndarray) -> DS.BitVector:
    """A Storm BitVector from a boolean array."""
    return DS.BitVector(len(mask), np.flatnonzero(mask).tolist())


def restrict(amdp: AMDP, allowed: np.ndarray):
    """The sub-MDP reachable from the initial state using only ``allowed`` choices.

    Once the AMDP's matrix has been read out of Storm (``amdp.matrix``), the sub-MDP is cut
    from it (:func:`_cut_submodel`): Storm's sub-system builder copies every state's valuation
    and choice label, which costs seconds on the paper's plant and minutes on a 3-robot team,
    while the checks need only the matrix, the state labels and the rewards. Otherwise, and for
    a mask that leaves a reachable state without a choice (which Storm refuses), Storm builds it.

    Returns:
        (submodel, new_to_old_state, new_to_old_choice)
    """
    if "matrix" in amdp.__dict__:
        cut = _cut_submodel(amdp, allowed)
        if cut is not None:
            return cut
    return storm_submodel(amdp, allowed)


def storm_submodel(amdp: AMDP, allowed: np.ndarray):
    """:func:`restrict`'s sub-MDP as Storm's sub-system builder makes it (the reference the cut
    sub-MDP is tested against)."""
    opts = stormpy.transformations.SubsystemBuilderOptions()
    opts.build_state_mapping = True
    opts.build_action_mapping = True
    res = stormpy.transformations.build_submodel(
        amdp.model,
        DS.BitVector(amdp.model.nr_states, True),
        bitvector(allowed),
        keep_unreachable_states=False,
        options=opts,
    )
    return res.model, np.asarray(res.new_to_old_state_index_mapping), np.asarray(res.new_to_old_action_index_mapping)


def reachable(amdp: AMDP, allowed: np.ndarray) -> np.ndarray:
    """States reachable from the initial state through ``allowed`` choices, ascending (Storm's
    sub-MDP keeps them in this order), by breadth-first search over ``amdp.matrix``."""
    choices = np.flatnonzero(allowed)
    P = amdp.matrix[choices]
    n = amdp.model.nr_states
    src = np.repeat(amdp.choice_state[choices], np.diff(P.indptr))
    graph = sp.csr_matrix((np.ones(P.nnz, dtype=np.int32), (src, P.indices)), shape=(n, n))
    return np.sort(breadth_first_order(graph, amdp.initial_state, directed=True, return_predecessors=False))


def _cut_submodel(amdp: AMDP, allowed: np.ndarray):
    """:func:`restrict`'s sub-MDP built from ``amdp.matrix``: the reachable states in their old
    order, each with its allowed choices in their old order, every state label and every reward
    model of the AMDP (None if a reachable state has no allowed choice)."""
    groups = amdp.row_groups
    states = reachable(amdp, allowed)
    if not np.add.reduceat(allowed, groups[:-1])[states].all():
        return None
    keep = np.zeros(amdp.model.nr_states, dtype=bool)
    keep[states] = True
    old = np.flatnonzero(allowed & keep[amdp.choice_state])
    rows = amdp.matrix[old]
    renumber = np.full(amdp.model.nr_states, -1, dtype=np.int64)
    renumber[states] = np.arange(len(states))
    cols = renumber[rows.indices]
    if (cols < 0).any():  # cannot happen for a reachable set; refuse rather than cut wrongly
        return None
    n = len(states)
    starts = np.searchsorted(old, groups[states])  # each state's first kept choice
    builder = DS.SparseMatrixBuilder[float](
        rows=len(old), columns=n, entries=rows.nnz, force_dimensions=True, has_custom_row_grouping=True, row_groups=n
    )
    builder.add_next_values(
        np.repeat(np.arange(len(old)), np.diff(rows.indptr)).tolist(),
        cols.tolist(),
        rows.data.tolist(),
        starts.tolist(),
    )
    labeling = stormpy.models.StateLabeling(n)
    for label in amdp.model.labeling.get_labels():
        labeling.add_label(label)
        labeling.set_states(label, DS.BitVector(n, np.flatnonzero(amdp.state_mask(label)[states]).tolist()))
    rewards = {name: amdp.reward_vector(name)[old] for name in amdp.model.reward_models}
    return with_rewards(builder.build(), labeling, rewards), states, old


def restricted_matrix(amdp: AMDP, sub, states: np.ndarray, old: np.ndarray) -> sp.csr_matrix:
    """The transition matrix of ``sub`` (:func:`restrict`'s sub-MDP), cut from the AMDP's when
    that is already read out of Storm (reading a matrix entry by entry is the slow part);
    otherwise read from ``sub`` itself.

    A sub-MDP keeps its choices' rows whole and numbers its states in their old order, so its
    row ``k`` is the AMDP's row ``old[k]`` with columns renumbered; the entry count is checked
    against Storm's.
    """
    if "matrix" not in amdp.__dict__:
        return sparse_matrix(sub)
    rows = amdp.matrix[old]
    renumber = np.full(amdp.model.nr_states, -1, dtype=np.int64)
    renumber[states] = np.arange(len(states))
    cols = renumber[rows.indices]
    if rows.nnz != sub.nr_transitions or (cols < 0).any():
        return sparse_matrix(sub)
    P = sp.csr_matrix((rows.data, cols, rows.indptr), shape=(len(old), len(states)))
    P.sort_indices()
    return P


def worst_run_mdp(model, reward_names: list[str], matrix: sp.csr_matrix | None = None) -> MD.SparseMdp:
    """Split every probabilistic branch into its own choice (see the module docstring).

    Row ``k`` of the result is the ``k``-th entry of ``model``'s matrix in row order (columns
    ascending within a choice), with probability 1 and its choice's rewards; each state keeps
    its choices' branches together. ``matrix`` is ``model``'s own, if the caller has it.
    """
    P = sparse_matrix(model) if matrix is None else matrix
    groups = row_groups(model)
    n = model.nr_states
    if P.shape != (model.nr_choices, n) or P.nnz != model.nr_transitions:
        raise ValueError(f"matrix: {P.shape} with {P.nnz} entries is not the model's ({model.nr_choices}, {n})")
    if (np.diff(groups) == 0).any():
        raise ValueError(f"model: state {int(np.flatnonzero(np.diff(groups) == 0)[0])} has no choice")
    if not P.has_sorted_indices:
        P = P.copy()
        P.sort_indices()
    builder = DS.SparseMatrixBuilder[float](
        rows=P.nnz, columns=n, entries=P.nnz, force_dimensions=True, has_custom_row_grouping=True, row_groups=n
    )
    builder.add_next_values(list(range(P.nnz)), P.indices.tolist(), [1.0] * P.nnz, P.indptr[groups[:-1]].tolist())
    choice_of_row = np.repeat(np.arange(P.shape[0]), np.diff(P.indptr))
    new_rewards = {name: action_rewards(model, name)[choice_of_row].tolist() for name in reward_names}
    return with_rewards(builder.build(), model.labeling, new_rewards)


@dataclass
class Values:
    """What Storm says of a policy or a mask.

    Attributes:
        finished: P(F finished) (for a mask: its minimum over schedulers inside).
        risk: Expected joint risk (for a mask: the maximum).
        energy: Expected total battery use.
        energy_per_robot: Expected battery use of each robot (for a mask: the maximum).
        energy_per_run: Largest battery use of each robot on any single run.
    """

    finished: float
    risk: float
    energy: float
    energy_per_robot: list[float]
    energy_per_run: list[float]

    def as_dict(self) -> dict:
        """The values as a plain dict (for JSON)."""
        return {
            "finished": self.finished,
            "risk": self.risk,
            "energy": self.energy,
            "energy_per_robot": self.energy_per_robot,
            "energy_per_run": self.energy_per_run,
        }

    def value_for(self, bound: vocab.Bound) -> float:
        """The value that a bound on the team (:data:`~assured_marl.vocabulary.TEAM_BOUNDS`) is
        on: P(finished) for C1, the risk for C3."""
        return {vocab.C1: self.finished, vocab.C3: self.risk}[bound]

    def meets(self, domain) -> dict[str, bool]:
        """C1, C2 per robot (in expectation and on every run) and C3: :func:`~assured_marl.vocabulary.meets`."""
        return meets(
            domain,
            finished=self.finished,
            risk=self.risk,
            energy_expected=self.energy_per_robot,
            energy_per_run=self.energy_per_run,
        )


def worst_case(amdp: AMDP, allowed: np.ndarray) -> Values:
    """Worst case over every scheduler (randomised, history-dependent) that keeps to ``allowed``."""
    sub, states, old = restrict(amdp, allowed)
    names = energy_rewards(amdp.domain.robots)
    runs = worst_run_mdp(sub, names, restricted_matrix(amdp, sub, states, old))
    return Values(
        finished=amdp.check(vocab.reach(vocab.FINISHED, "min"), sub),
        risk=amdp.check(vocab.total(vocab.RISK, "max"), sub),
        energy=amdp.check(vocab.total(vocab.ENERGY, "max"), sub),
        energy_per_robot=[amdp.check(vocab.total(n, "max"), sub) for n in names],
        energy_per_run=[amdp.check(vocab.total(n, "max"), runs) for n in names],
    )


def verify_plan(amdp: AMDP, choice: np.ndarray) -> Values:
    """Values of a deterministic memoryless plan (``choice[s]`` = global choice index).

    Restricting the MDP to one choice per state leaves a model whose min and max agree: the
    plan's own values.
    """
    allowed = np.zeros(amdp.model.nr_choices, dtype=bool)
    allowed[choice[choice >= 0]] = True
    return worst_case(amdp, allowed)


def verify_randomised(amdp: AMDP, probs: sp.csr_matrix | np.ndarray) -> Values:
    """Values of a memoryless randomised policy (``probs[c]`` = probability of choice c in its
    state), from the DTMC it induces, built here and checked by Storm."""
    probs = np.asarray(probs, dtype=float).ravel()
    n = amdp.model.nr_states
    weights = sp.csr_matrix((probs, (amdp.choice_state, np.arange(len(probs)))), shape=(n, len(probs)))
    T = (weights @ amdp.matrix).tocsr()
    T.sum_duplicates()
    T.sort_indices()
    empty = int(np.sum(np.diff(T.indptr) == 0))
    builder = DS.SparseMatrixBuilder[float](rows=n, columns=n, entries=T.nnz + empty)
    for s in range(n):
        lo, hi = T.indptr[s], T.indptr[s + 1]
        if hi == lo:  # a state the policy never decides in (unreachable): make it absorbing
            builder.add_next_value(s, s, 1.0)
        for k in range(lo, hi):
            builder.add_next_value(s, int(T.indices[k]), float(T.data[k]))
    names = [vocab.ENERGY, vocab.RISK, *energy_rewards(amdp.domain.robots)]
    rewards = {name: list(weights @ amdp.reward_vector(name)) for name in names}
    dtmc = with_rewards(builder.build(), amdp.model.labeling, rewards, dtmc=True)
    support = probs > vocab.NEGLIGIBLE
    per_run = worst_case(amdp, support).energy_per_run
    return Values(
        finished=amdp.check(vocab.reach(vocab.FINISHED), dtmc),
        risk=amdp.check(vocab.total(vocab.RISK), dtmc),
        energy=amdp.check(vocab.total(vocab.ENERGY), dtmc),
        energy_per_robot=[amdp.check(vocab.total(n), dtmc) for n in names[2:]],
        energy_per_run=per_run,
    )


def mix_values(weights, each: list[Values], robots: int) -> Values:
    """The values of a mix drawn once at the start of a run: expectations are the weighted mean
    of its components', and battery on every run the largest of any component that can be drawn."""
    w = np.asarray(weights, dtype=float)
    return Values(
        finished=float(w @ [v.finished for v in each]),
        risk=float(w @ [v.risk for v in each]),
        energy=float(w @ [v.energy for v in each]),
        energy_per_robot=[float(w @ [v.energy_per_robot[i] for v in each]) for i in range(robots)],
        energy_per_run=[max(v.energy_per_run[i] for v, wk in zip(each, w) if wk > 0) for i in range(robots)],
    )
