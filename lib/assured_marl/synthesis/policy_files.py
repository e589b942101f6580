"""Policy files: ``policy.json`` (one memoryless policy or a mix of plans) and the paper's
``rin_rto_id`` lines.

``policy.json`` is keyed by the exported PRISM model's own variable names and action labels, so
that other tools can read it::

    {"domain": "nuclear_plant",
     "states": [{"state": {vocab.robot_var(1): 0, "r2": 0, "v0": 0, ...}, "actions": {"visit0_3_1": 1.0}}, ...]}

A mix of plans, drawn once at the start of a run, is
``{"domain": ..., "components": [{"weight": w, "states": [...]}, ...]}``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP
from assured_marl.errors import PolicyError
from assured_marl.synthesis.files import Stage2FileError, read_policy_file
from assured_marl.synthesis.verification import Values, mix_values, restrict, verify_plan, verify_randomised

SUM_SLACK = 1e-6
"""How far a file's probabilities (or weights) may sum from 1: files round what they write."""


def _component_json(amdp: AMDP, probs: np.ndarray) -> list[dict]:
    labels = amdp.choice_labels
    done = amdp.state_mask(vocab.DONE)
    _, states, _ = restrict(amdp, probs > vocab.NEGLIGIBLE)
    rows = []
    for s in states:
        if done[s]:
            continue
        lo, hi = amdp.row_groups[s], amdp.row_groups[s + 1]
        rows.append(
            {
                "state": amdp.prism_valuation(int(s)),
                "actions": {labels[c]: float(probs[c]) for c in range(lo, hi) if probs[c] > vocab.NEGLIGIBLE},
            }
        )
    return rows


def policy_to_json(amdp: AMDP, components: list[tuple[float, np.ndarray]]) -> dict:
    """The JSON form of a policy: its reachable non-done states with their action distribution."""
    if len(components) == 1:
        return {"domain": amdp.domain.name, "states": _component_json(amdp, components[0][1])}
    return {
        "domain": amdp.domain.name,
        "components": [{"weight": float(w), "states": _component_json(amdp, p)} for w, p in components],
    }


def _component_from_json(amdp: AMDP, rows, where: str) -> np.ndarray:
    if not isinstance(rows, list):
        raise PolicyError(f"{where}: expected a list (got {type(rows).__name__})")
    labels = amdp.choice_labels
    probs = np.zeros(amdp.model.nr_choices)
    seen = np.zeros(amdp.model.nr_states, dtype=bool)
    for j, row in enumerate(rows):
        f = f"{where}[{j}]"
        try:
            s = amdp.find_state(row.get("state", {}) if isinstance(row, dict) else {})
        except ValueError as exc:
            raise PolicyError(f"{f}.state.{exc}") from None
        if s is None:
            raise PolicyError(
                f"{f}.state: no such state in the model (got {row.get('state') if isinstance(row, dict) else row!r})"
            )
        if seen[s]:  # two rows for one state would add their probabilities (a "policy" beyond 1)
            raise PolicyError(f"{f}.state: state listed twice (got {row.get('state')!r})")
        acts = row.get("actions")
        if not isinstance(acts, dict) or not acts:
            raise PolicyError(f"{f}.actions: expected a non-empty mapping (got {acts!r})")
        lo, hi = amdp.row_groups[s], amdp.row_groups[s + 1]
        here = {labels[c]: c for c in range(lo, hi)}
        for name, p in acts.items():
            if name not in here:
                raise PolicyError(f"{f}.actions: action not available in this state (got {name!r})")
            if not isinstance(p, (int, float)) or isinstance(p, bool) or not math.isfinite(p) or p < 0:
                raise PolicyError(f"{f}.actions.{name}: must be a probability (got {p!r})")
            probs[here[name]] = float(p)
        total = sum(acts.values())
        if abs(total - 1.0) > SUM_SLACK:
            raise PolicyError(f"{f}.actions: probabilities must sum to 1 (got {total!r})")
        seen[s] = True
    # States the file does not list must be unreachable under it, or done: they take their first
    # choice only to make the vector whole. A reachable one left out would be decided by Storm's
    # choice order, not by the file, so it is refused rather than verified.
    for s in np.flatnonzero(~seen):
        probs[amdp.row_groups[s]] = 1.0
    _, reached, _ = restrict(amdp, probs > vocab.NEGLIGIBLE)
    done = amdp.state_mask(vocab.DONE)
    missing = [int(s) for s in reached if not seen[s] and not done[s]]
    if missing:
        raise PolicyError(
            f"{where}: a state the policy reaches is not listed (got {amdp.prism_valuation(missing[0])}; "
            f"{len(missing)} such states): a policy file must give the actions of every state it reaches"
        )
    return probs


def policy_from_json(amdp: AMDP, data, source: str = "<policy>") -> list[tuple[float, np.ndarray]]:
    """A policy file's plans as ``[(weight, probs)]``; errors name the file, field and value."""
    if not isinstance(data, dict):
        raise PolicyError(f"{source}: expected a JSON object (got {type(data).__name__})")
    if data.get("domain") != amdp.domain.name:
        raise PolicyError(
            f"{source}: domain: policy is for another domain (got {data.get('domain')!r}, model is {amdp.domain.name!r})"
        )
    if "components" in data and "states" in data:
        raise PolicyError(f"{source}: give either states (one policy) or components (a mix), not both")
    if "components" in data:
        comps = data["components"]
        if not isinstance(comps, list) or not comps:
            raise PolicyError(f"{source}: components: expected a non-empty list (got {comps!r})")
        out = []
        for k, c in enumerate(comps):
            w = c.get("weight") if isinstance(c, dict) else None
            if not isinstance(w, (int, float)) or isinstance(w, bool) or not 0 <= w <= 1:
                raise PolicyError(f"{source}: components[{k}].weight: must be a probability (got {w!r})")
            out.append((float(w), _component_from_json(amdp, c.get("states"), f"{source}: components[{k}].states")))
        total = sum(w for w, _ in out)
        if abs(total - 1.0) > SUM_SLACK:
            raise PolicyError(f"{source}: components: weights must sum to 1 (got {total!r})")
        return out
    return [(1.0, _component_from_json(amdp, data.get("states"), f"{source}: states"))]


def load_policy(amdp: AMDP, path: str | Path) -> list[tuple[float, np.ndarray]]:
    """Read a ``policy.json`` for this model (:func:`~.files.read_policy_file`, then
    :func:`policy_from_json`)."""
    try:
        data = read_policy_file(path)
    except Stage2FileError as exc:
        raise PolicyError(str(exc)) from None
    return policy_from_json(amdp, data, str(path))


def verify_components(amdp: AMDP, components: list[tuple[float, np.ndarray]]) -> tuple[Values, list[Values]]:
    """Storm's values of each component and of the mix (per-run battery: the worst component)."""
    each = []
    for _, probs in components:
        det = np.all((probs < vocab.NEGLIGIBLE) | (probs > 1 - vocab.NEGLIGIBLE))
        each.append(verify_plan(amdp, np.flatnonzero(probs > 0.5)) if det else verify_randomised(amdp, probs))
    w = np.array([c[0] for c in components])
    n = amdp.domain.robots
    return mix_values(w, each, n), each


def rin_rto_lines(amdp: AMDP, probs: np.ndarray) -> list[str]:
    """The paper's ``rin_rto_id`` lines along the policy's most likely run."""
    P = amdp.matrix
    done = amdp.state_mask(vocab.DONE)
    s = amdp.initial_state
    lines = []
    for _ in range(amdp.model.nr_states):
        if done[s]:
            break
        lo, hi = amdp.row_groups[s], amdp.row_groups[s + 1]
        c = lo + int(np.argmax(probs[lo:hi]))
        act = amdp.actions.get(amdp.choice_labels[c])
        lines.append(act.rin_rto_id if act else amdp.choice_labels[c])
        row = P.getrow(c)
        s = int(row.indices[np.argmax(row.data)])
    return lines
