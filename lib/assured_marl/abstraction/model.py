"""The AMDP built by Storm: the sparse model, its action table and PCTL checks.

Every later stage works on the stormpy sparse model held by :class:`AMDP`.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import stormpy

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.prism import DEFAULT_MAX_STATES, MAX_HORIZON, Action, actions, check_model_size, to_prism
from assured_marl.atomic import write_text
from assured_marl.domain import Domain
from assured_marl.errors import CheckError

PRECISION = 1e-10
"""Storm's solver precision for every check: the default (1e-6) is too coarse to compare Storm's
values with an LP's to 1e-6."""


def storm_environment(*, sound: bool = False, exact: bool = False, precision: float = PRECISION) -> stormpy.Environment:
    """A Storm environment: ``sound`` for sound solvers, ``exact`` for exact arithmetic."""
    env = stormpy.Environment()
    se = env.solver()
    if sound:
        se.force_soundness = True
    if exact:
        se.force_exact = True
    rational = stormpy.Rational(str(Fraction(precision).limit_denominator(10**12)))
    se.min_max().precision = rational
    se.native().precision = rational
    # multi-objective queries stop at a relative gap (default 1e-4): tighten it so that Storm's
    # constrained optimum can be compared with the LP's
    env.modelchecker().multi().precision = stormpy.Rational("1/1000000")
    return env


def with_rewards(matrix, labeling, rewards: dict[str, Sequence[float]], *, dtmc: bool = False):
    """A Storm model over ``matrix`` and ``labeling`` with the given reward vectors: per choice
    on an MDP, per state on a DTMC (``dtmc``). Every re-weighted or restricted model is built here."""
    kind = "optional_state_reward_vector" if dtmc else "optional_state_action_reward_vector"
    # plain floats: pybind11 converts a list of NumPy scalars to a vector several times slower
    comps = stormpy.models.SparseModelComponents(
        transition_matrix=matrix,
        state_labeling=labeling,
        reward_models={
            k: stormpy.models.SparseRewardModel(**{kind: v if isinstance(v, list) else np.asarray(v, float).tolist()})
            for k, v in rewards.items()
        },
    )
    return stormpy.models.SparseDtmc(comps) if dtmc else stormpy.models.SparseMdp(comps)


def set_bits(bits: stormpy.datastructures.BitVector) -> np.ndarray:
    """The indices of a Storm BitVector's set bits, ascending.

    Read from its serialised form (the size, then 64-bit buckets, bit 0 the highest bit of the
    first), one Python int a bucket: iterating the vector costs a Python call a set bit, which
    was a fifth of pricing a share (the scheduler's support is one bit per choice)."""
    size, *buckets = bits.store_as_string().split()
    words = np.array([int(b) for b in buckets], dtype=np.uint64)
    return np.flatnonzero(np.unpackbits(words.astype(">u8").view(np.uint8))[: int(size)])


@lru_cache(maxsize=256)
def parsed_properties(formula: str) -> tuple:
    """Storm's parse of a property on no program (a model handed to Storm as a matrix): the
    same few formulas are checked on thousands of share sub-models, and parsing costs a
    millisecond each time. A formula Storm refuses raises, and is not cached."""
    return tuple(stormpy.parse_properties(formula))


def parse_program(prism_text: str) -> stormpy.PrismProgram:
    """Parse PRISM text with Storm, naming the file in a one-line error."""
    fd, tmp = tempfile.mkstemp(suffix=".prism")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(prism_text)
        return stormpy.parse_prism_program(tmp)
    finally:
        os.unlink(tmp)


def sparse_matrix(model) -> sp.csr_matrix:
    """A Storm transition matrix as scipy CSR (rows are choices).

    Iterating the matrix yields its entries in row order, which is several times faster than
    asking for each row's entries; the row lengths give the row boundaries.
    """
    tm = model.transition_matrix
    lengths = np.fromiter((len(tm.get_row(r)) for r in range(tm.nr_rows)), dtype=np.int64, count=tm.nr_rows)
    entries = list(tm)
    cols = np.fromiter((e.column for e in entries), dtype=np.int64, count=len(entries))
    vals = np.fromiter((e.value for e in entries), dtype=float, count=len(entries))
    indptr = np.concatenate([[0], np.cumsum(lengths)])
    return sp.csr_matrix((vals, cols, indptr), shape=(tm.nr_rows, tm.nr_columns))


def row_groups(model) -> np.ndarray:
    """Choice index range of each state: choices of ``s`` are ``groups[s]:groups[s+1]``."""
    return np.asarray(list(model.nondeterministic_choice_indices), dtype=np.int64)


def action_rewards(model, name: str) -> np.ndarray:
    """State-action reward of each choice (the AMDP's rewards are all on actions)."""
    rm = model.reward_models[name]
    return (
        np.asarray(rm.state_action_rewards, dtype=float) if rm.has_state_action_rewards else np.zeros(model.nr_choices)
    )


@dataclass
class AMDP:
    """The abstract MDP of a domain, built by Storm with choice labels and state valuations.

    Attributes:
        domain: The domain it abstracts.
        prism: The PRISM text it was built from.
        program: The parsed PRISM program.
        model: The stormpy sparse MDP.
        build_seconds: Wall time of parsing and building.
    """

    domain: Domain
    prism: str
    program: stormpy.PrismProgram
    model: stormpy.SparseMdp
    build_seconds: float
    actions: dict[str, Action] = field(default_factory=dict)
    env: stormpy.Environment = field(default_factory=storm_environment)

    # ------------------------------------------------------------------ size and structure
    @property
    def initial_state(self) -> int:
        """Index of the initial state in the sparse model."""
        return int(self.model.initial_states[0])

    def summary(self) -> dict[str, float]:
        """States, choices and transitions of the built model."""
        return {
            "states": self.model.nr_states,
            "transitions": self.model.nr_transitions,
            "choices": self.model.nr_choices,
            "build_seconds": round(self.build_seconds, 3),
        }

    @cached_property
    def row_groups(self) -> np.ndarray:
        """Choice index range of each state: choices of ``s`` are ``row_groups[s]:row_groups[s+1]``."""
        return row_groups(self.model)

    @cached_property
    def choice_state(self) -> np.ndarray:
        """The state each choice belongs to."""
        return np.repeat(np.arange(self.model.nr_states), np.diff(self.row_groups))

    @cached_property
    def matrix(self) -> sp.csr_matrix:
        """The transition matrix, choices x states, read once from Storm."""
        return sparse_matrix(self.model)

    @cached_property
    def choice_labels(self) -> list[str]:
        """The action label of each choice ("" for the unlabelled self-loops of done states),
        read label by label: one BitVector per label is far faster than a query per choice."""
        lab = self.model.choice_labeling
        out = [""] * self.model.nr_choices
        for name in lab.get_labels():
            for c in lab.get_choices(name):
                out[c] = name
        return out

    def state_mask(self, label: str) -> np.ndarray:
        """Which states carry ``label`` (cached: labels never change)."""
        cache = self.__dict__.setdefault("_label_masks", {})
        if label not in cache:
            states = self.model.labeling.get_states(label)
            cache[label] = np.fromiter(
                (states.get(s) for s in range(self.model.nr_states)), dtype=bool, count=self.model.nr_states
            )
        return cache[label].copy()

    def reward_vector(self, name: str) -> np.ndarray:
        """State-action reward of each choice (the models only carry action rewards); read from
        Storm once (each check of a mask cuts every reward model), as rewards never change."""
        cache = self.__dict__.setdefault("_reward_vectors", {})
        if name not in cache:
            cache[name] = action_rewards(self.model, name)
        return cache[name].copy()

    @cached_property
    def variables(self) -> dict[str, np.ndarray]:
        """Each PRISM variable's value in every state, read from Storm in one call per variable
        (booleans as 0/1, so the form is uniform), in Storm's sorted order of names."""
        sv = self.model.state_valuations
        cols = {}
        for module in self.program.modules:
            for v in module.integer_variables:
                cols[v.name] = np.asarray(sv.get_int64_values(v.expression_variable), dtype=np.int64)
            for v in module.boolean_variables:
                col = np.zeros(self.model.nr_states, dtype=np.int64)
                col[list(sv.get_boolean_values(v.expression_variable))] = 1  # a BitVector: its set bits
                cols[v.name] = col
        present = set(json.loads(str(sv.to_json(self.initial_state))))  # Storm drops constants
        return {k: cols[k] for k in sorted(cols) if k in present}

    def valuation(self, s: int) -> dict[str, int]:
        """The PRISM variables of state ``s`` (booleans as 0/1, for lookups)."""
        return {k: int(col[s]) for k, col in self.variables.items()}

    @cached_property
    def boolean_variables(self) -> frozenset[str]:
        """Names of the model's bool variables (``failed``)."""
        return frozenset(v.name for m in self.program.modules for v in m.boolean_variables)

    def prism_valuation(self, s: int) -> dict[str, int | bool]:
        """The PRISM variables of state ``s`` with PRISM's own types, as files carry them:
        booleans as ``true``/``false``, so a tool matching the model's valuations finds them."""
        return {k: (bool(v) if k in self.boolean_variables else v) for k, v in self.valuation(s).items()}

    @cached_property
    def state_index(self) -> dict[tuple, int]:
        """State index by valuation tuple, in :attr:`variables` order."""
        return {key: s for s, key in enumerate(zip(*(c.tolist() for c in self.variables.values())))}

    def find_state(self, valuation: dict[str, int]) -> int | None:
        """Index of the state with this valuation (ints or bools), or None when there is none.

        A value that is neither an integer nor a bool is a ``ValueError`` naming the variable."""
        try:
            return self.state_index.get(tuple(vocab.state_value(k, valuation[k]) for k in self.variables))
        except KeyError:
            return None

    # ------------------------------------------------------------------ checking
    def check(
        self, formula: str, model=None, *, extract_scheduler: bool = False, max_horizon: int | None = MAX_HORIZON
    ):
        """Model-check a PCTL property; returns the value at the initial state.

        With ``extract_scheduler`` returns ``(value, scheduler)``. A step or reward bound above
        ``max_horizon`` is refused before Storm starts (:func:`check_horizon`).
        """
        target = model if model is not None else self.model
        self._check_names(formula, target)
        try:
            with storm_log_off():  # Storm logs a parse error over several lines of its own
                # a model handed to Storm as a matrix (direct_build) has no program: labels are names
                props = stormpy.parse_properties(formula, self.program) if self.program else parsed_properties(formula)
        except RuntimeError as exc:
            raise CheckError(f"property {formula!r}: {_parse_problem(str(exc))}") from None
        if not props:
            raise CheckError(f"property {formula!r}: nothing to check")
        check_horizon(formula, str(props[0].get_raw_formula()), max_horizon)
        try:
            res = stormpy.model_checking(target, props[0], extract_scheduler=extract_scheduler, environment=self.env)
        except RuntimeError as exc:
            raise CheckError(f"property {formula!r}: {str(exc).strip().splitlines()[-1]}") from None
        value = _value_at(res, int(target.initial_states[0]))
        return (value, res.get_scheduler()) if extract_scheduler else value

    def _check_names(self, formula: str, target) -> None:
        """Name an unknown label or reward model in one line, before Storm logs its own error."""
        rewards = set(re.findall(r'\{"([^"]*)"\}', formula))  # R{"r"}, and reward bounds F{"r"}<=k
        labels = set(re.findall(r'"([^"]*)"', re.sub(r'\{"[^"]*"\}', "", formula)))
        have_r = set(target.reward_models.keys())
        have_l = set(target.labeling.get_labels())
        for r in sorted(rewards - have_r):
            raise CheckError(f"property {formula!r}: unknown reward model {r!r} (have {sorted(have_r)})")
        for lab in sorted(labels - have_l):
            raise CheckError(f"property {formula!r}: unknown label {lab!r} (have {sorted(have_l)})")


_BOUND = re.compile(r'(?:\bU|\bC|\bI)(?:rew\{"[^"]*"\})?\s*(?:<=|<|>=|>|=|\[)')


def _bound_expressions(text: str) -> list[str]:
    """The bound expressions in a formula as Storm prints it (``U<=(1000 * 1000000)``, ``U[3, 9]``)."""
    text = re.sub(r'"[^"]*"', '""', text)  # a label may hold anything
    out = []
    for m in _BOUND.finditer(text):
        i, depth, start = m.end(), 0, m.end()
        while i < len(text):
            ch = text[i]
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0 and (ch in '],"' or (ch == " " and text[start:i].strip())):
                out.append(text[start:i].strip())
                if ch != ",":
                    break
                start = i + 1
            i += 1
        else:
            out.append(text[start:].strip())
    return [e for e in out if e]


def _number(expr: str) -> float | None:
    """An arithmetic expression of numbers (what Storm prints for ``1000*1000000``), or None."""
    import ast

    def ev(n):
        if isinstance(n, ast.Constant) and isinstance(n.value, (int, float)) and not isinstance(n.value, bool):
            return n.value
        if isinstance(n, ast.UnaryOp) and isinstance(n.op, (ast.USub, ast.UAdd)):
            return -ev(n.operand) if isinstance(n.op, ast.USub) else ev(n.operand)
        if isinstance(n, ast.BinOp) and isinstance(n.op, (ast.Add, ast.Sub, ast.Mult, ast.Div)):
            a, b = ev(n.left), ev(n.right)
            ops = {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b}
            return ops[type(n.op)] if type(n.op) in ops else a / b
        raise ValueError

    try:
        return float(ev(ast.parse(expr[:200], mode="eval").body))
    except (ValueError, SyntaxError, ZeroDivisionError, OverflowError, RecursionError):
        return None


def check_horizon(formula: str, parsed: str, max_horizon: int | None) -> None:
    """Refuse, in one line naming ``--max-horizon``, a bounded property whose bound is above
    ``max_horizon`` (None: no limit), or one whose bound is not a number."""
    if max_horizon is None:
        return
    for expr in _bound_expressions(parsed):
        value = _number(expr)
        if value is None:
            raise CheckError(f"property {formula!r}: the bound {expr[:50]!r} is not a number")
        if value > max_horizon:
            raise CheckError(
                f"property {formula!r}: bound {value:,.0f} is above --max-horizon {max_horizon:,} "
                "(Storm takes a pass over the model per step and cannot be interrupted; raise it to check anyway)"
            )


def _parse_problem(message: str) -> str:
    """The line of a Storm parse error that says what is wrong (its last line is only a caret)."""
    lines = [x.strip() for x in message.strip().splitlines() if x.strip() and set(x.strip()) != {"^"}]
    said = [x for x in lines if "error" in x.lower() or "expecting" in x.lower()]
    return (said or lines or ["cannot parse"])[-1][:200]


class storm_log_off:
    """Storm's own log off within a block (its warnings and errors come back to us as values
    or exceptions, each said in one line)."""

    def __enter__(self):
        import stormpy.developer as dev

        self._level = dev.get_log_level()
        dev.set_log_level(dev.LogLevel.OFF)

    def __exit__(self, *exc):
        import stormpy.developer as dev

        dev.set_log_level(self._level)
        return False


def _value_at(res, s: int) -> float | bool:
    """A float for quantitative results, a bool for qualitative ones (e.g. an infeasible multi)."""
    if res.is_quantitative and hasattr(res, "get_value"):
        return float(res.get_value(s))
    return bool(res.get_truth_values_vector().get(s))


def build_amdp(domain: Domain, *, prism_text: str | None = None, max_states: int | None = DEFAULT_MAX_STATES) -> AMDP:
    """Export the domain to PRISM and build it with Storm.

    A joint model estimated above ``max_states`` is refused before anything is built
    (:func:`~assured_marl.abstraction.prism.check_model_size`). Exploration checks are on, so an
    out-of-range update or probabilities that do not sum to 1 are errors, not silent wrap-arounds.
    """
    check_model_size(domain, max_states)
    text = prism_text if prism_text is not None else to_prism(domain)
    t0 = time.perf_counter()
    program = parse_program(text)
    opts = stormpy.BuilderOptions(build_full=True)
    opts.set_exploration_checks(True)
    model = stormpy.build_model(program, options=opts)
    elapsed = time.perf_counter() - t0
    return AMDP(domain, text, program, model, elapsed, actions(domain))


def write_prism(amdp: AMDP, path: str | Path) -> Path:
    """Write the model's PRISM text to ``path``, atomically."""
    return write_text(path, amdp.prism)
