"""Per-robot masks of a composition, their check without the joint model, and the replay of the
composed plans on the joint model.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.domain import Domain
from assured_marl.synthesis.mask_checks import check_complete, check_mask
from assured_marl.synthesis.masks import MaskError, derive_mask, mask_from_json
from assured_marl.synthesis.sub_domains import sub_domain
from assured_marl.synthesis.verification import Values, verify_plan, worst_case

if TYPE_CHECKING:
    from assured_marl.synthesis.composition import Composition


def derive_robot_masks(domain: Domain, comp: Composition) -> None:
    """Per-robot masks with C1's and C3's slack shared equally between the working robots."""
    parts = comp.parts
    k = len(parts)
    # each team bound's slack on the scale where the robots' values add (C1 = 0: no slack to share)
    slack = {
        b: b.team_bound(domain) - sum(b.team_value(p.values.value_for(b)) for p in parts) for b in vocab.TEAM_BOUNDS
    }
    for p in parts:
        own = {b: b.share(p.values.value_for(b), slack[b], k) for b in vocab.TEAM_BOUNDS}
        p.bounds = {b.field: own[b] for b in vocab.BOUNDS if b in own}
        d = p.amdp.domain.with_constraints(c1=min(1.0, own[vocab.C1]), c3=max(0.0, own[vocab.C3]))
        p.mask = derive_mask(p.amdp, p.plan, vocab.CERTIFIED, domain=d)
    worst = [p.mask.worst for p in parts]
    finished, risk = float(np.prod([w.finished for w in worst])), float(sum(w.risk for w in worst))
    per_run = [w.energy_per_run[0] for w in worst] + [0.0] * (domain.robots - k)
    meets = vocab.meets(domain, finished=finished, risk=risk, energy_per_run=per_run)
    comp.worst = {
        "finished": finished,
        "risk": risk,
        "energy_per_run": per_run,
        "meets": meets,
        "states_with_choice": [p.mask.freedom.get("with_choice", 0) for p in parts],
    }


def verify_on_monolithic(amdp: AMDP, comp: Composition) -> tuple[Values, int]:
    """Run the composed plans one robot after another on the joint AMDP and check with Storm.

    Returns Storm's values and the number of joint states where a robot's plan had no joint
    counterpart (0 means the composed plan is exactly a joint plan). Plans that pass through
    rooms they do not serve count their own visits only, which the joint model's shared counters
    cannot replay, so they are refused.
    """
    if any(p.option.through for p in comp.parts):
        raise ValueError(
            "verify_on_monolithic: pass-through plans count their own visits; the joint model cannot replay them"
        )
    d = amdp.domain
    labels = amdp.choice_labels
    groups = amdp.row_groups
    P = amdp.matrix
    done = amdp.state_mask(vocab.DONE)
    sub_choice = []
    for part in comp.parts:
        sa = part.amdp
        # Storm leaves constant variables (rooms the robot does not own) out of its valuations
        table = {
            tuple(sorted(sa.valuation(int(s)).items())): sa.choice_labels[int(part.plan[s])]
            for s in range(sa.model.nr_states)
        }
        sub_choice.append((set(sa.valuation(0)), table))
    choice = np.full(amdp.model.nr_states, -1, dtype=np.int64)
    unmapped = 0
    todo, seen = [amdp.initial_state], {amdp.initial_state}
    while todo:
        s = todo.pop()
        lo, hi = groups[s], groups[s + 1]
        choice[s] = lo
        if not done[s]:
            val = amdp.valuation(int(s))
            c = _joint_choice(d, comp, sub_choice, val, labels, lo, hi)
            if c is None:
                unmapped += 1
            else:
                choice[s] = c
        row = P.getrow(choice[s])
        for t in row.indices:
            if t not in seen:
                seen.add(int(t))
                todo.append(int(t))
    for s in np.flatnonzero(choice < 0):
        choice[s] = groups[s]
    return verify_plan(amdp, choice), unmapped


def _joint_choice(d: Domain, comp: Composition, sub_choice, val: dict, labels, lo: int, hi: int):
    rad = set(d.radioactive)
    before = {k: 0 for k in d.room_ids}  # visits made by the robots that went first (all done)
    for j, part in enumerate(comp.parts, start=1):
        q = dict(part.option.quota)
        own = {k: min(q.get(k, 0), max(0, val[vocab.visits_var(k)] - before[k])) for k in d.room_ids}
        finished = all(own[k] >= q.get(k, 0) for k in d.room_ids) and val[vocab.robot_var(j)] not in rad
        if finished:
            for k in d.room_ids:
                before[k] += q.get(k, 0)
            continue
        sub_val = {
            vocab.FAILED: 0,
            vocab.robot_var(1): val[vocab.robot_var(j)],
            **{vocab.visits_var(k): own[k] for k in d.room_ids},
        }
        if d.radioactive:
            sub_val[vocab.entry_var(1)] = val[vocab.entry_var(j)]
        keys, table = sub_choice[j - 1]
        label = table.get(tuple(sorted((k, v) for k, v in sub_val.items() if k in keys)))
        if label is None or vocab.label_robot(label) != 1:
            return None
        want = vocab.relabel(label, j)
        for c in range(lo, hi):
            if labels[c] == want:
                return c
        return None
    return None


def check_composition_mask(domain: Domain, data: dict, source: str = "<mask>") -> tuple[dict, dict[str, bool]]:
    """Storm's worst case of a compositional ``mask.json``, without the joint model.

    Each robot's mask is checked on its own sub-model (built from its quota), and the worst cases
    compose as in :func:`compose`: P(finished) multiplies, risk adds, each robot's battery is its
    own. Returns the composed worst case and :func:`~assured_marl.vocabulary.meets` of it.
    """

    def each_robot():
        for j, i, sub, states in working_robots(domain, data, source):
            amdp = build_amdp(sub)
            allowed = mask_from_json(amdp, {"states": states}, f"{source}: robots[{j}]").allowed
            check_complete(amdp, allowed, states, source, f"robots[{j}].states")
            yield i, worst_case(amdp, allowed)

    return composed(domain, each_robot())


def composed(domain: Domain, worst_cases) -> tuple[dict, dict[str, bool]]:
    """The team's worst case from each working robot's ``(robot, worst case)``: P(finished)
    multiplies, risk adds, each robot's battery on every run is its own; and
    :func:`~assured_marl.vocabulary.meets` of it."""
    finished, risk, per_run = 1.0, 0.0, [0.0] * domain.robots
    for i, worst in worst_cases:
        finished *= worst.finished
        risk += worst.risk
        per_run[i - 1] = worst.energy_per_run[0]
    values = {"finished": finished, "risk": risk, "energy_per_run": per_run}
    return values, vocab.meets(domain, finished=finished, risk=risk, energy_per_run=per_run)


def working_robots(domain: Domain, data: dict, source: str):
    """A compositional ``mask.json`` checked whole (:func:`check_mask`), then each working robot
    as ``(entry index, robot, its sub-domain, its mask rows)``; idle robots are skipped."""
    check_mask(data, domain, source)  # every robot once, quotas that serve every room, no empty mask
    for j, robot in enumerate(data["robots"]):
        if not robot.get("quota"):
            continue  # an idle robot: it owns no rooms (and check_mask saw that its mask is empty)
        try:
            i = int(robot["robot"])
            quota = {int(k): int(q) for k, q in robot["quota"].items()}
        except (KeyError, TypeError, ValueError, AttributeError):
            raise MaskError(f"{source}: robots[{j}]: needs 'robot' and 'quota' ({{room: visits}})") from None
        if not 1 <= i <= domain.robots or not set(quota) <= set(domain.room_ids):
            raise MaskError(
                f"{source}: robots[{j}]: robot or rooms not in this domain (got robot {i}, rooms {sorted(quota)})"
            )
        through = robot.get("pass_through", False)
        if not isinstance(through, bool):
            raise MaskError(f"{source}: robots[{j}].pass_through: must be true or false (got {through!r:.100})")
        yield j, i, sub_domain(domain, quota, through), robot["states"]
