"""Per-robot masks of a composition, their check without the joint model, and the replay of the
composed plans on the joint model.
"""

from __future__ import annotations

import math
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
    """Per-robot masks, with C1's and C3's slack split between the working robots by need.

    The slack of a team bound is what the robots' plans leave of it, on the scale where their
    values add (:meth:`~assured_marl.vocabulary.Bound.team_value`). Each robot's need is what
    its mask spends of the whole slack when it has it alone. The slack is then split max-min
    fairly (:func:`fair_shares`): a robot that needs less than an equal part gets its need, and
    the others share the rest equally. An equal split would leave a robot whose battery closes
    its mask holding slack it cannot use, while a robot next to the reactor, whose risk closes
    its mask, had too little to keep any choice. Every mask is checked by Storm against its own
    share, and the shares add up to the team's slack, so the composed worst case meets C1 and C3.
    """
    parts = comp.parts
    slack = {
        b: b.team_bound(domain) - sum(b.team_value(p.values.value_for(b)) for p in parts) for b in vocab.TEAM_BOUNDS
    }
    alone = [_robot_mask(p, {b: slack[b] for b in vocab.TEAM_BOUNDS}) for p in parts]
    need = {b: [_spent(b, p, m) for p, m in zip(parts, alone)] for b in vocab.TEAM_BOUNDS}
    shares = {b: fair_shares(need[b], slack[b]) for b in vocab.TEAM_BOUNDS}
    for i, p in enumerate(parts):
        own = {b: shares[b][i] for b in vocab.TEAM_BOUNDS}
        # a robot whose share covers its need keeps the mask it grew alone: it was checked
        # against the whole slack and spends no more than its share of it
        enough = all(abs(need[b][i]) <= abs(own[b]) + vocab.TOLERANCE for b in vocab.TEAM_BOUNDS)
        p.mask = alone[i] if enough else _robot_mask(p, own)
        p.bounds = {b.field: b.share(p.values.value_for(b), own[b], 1) for b in vocab.BOUNDS if b in own}
    worst = [p.mask.worst for p in parts]
    finished, risk = float(np.prod([w.finished for w in worst])), float(sum(w.risk for w in worst))
    per_run = [w.energy_per_run[0] for w in worst] + [0.0] * (domain.robots - len(parts))
    meets = vocab.meets(domain, finished=finished, risk=risk, energy_per_run=per_run)
    comp.worst = {
        "finished": finished,
        "risk": risk,
        "energy_per_run": per_run,
        "meets": meets,
        "states_with_choice": [p.mask.freedom.get("with_choice", 0) for p in parts],
        # an infinite share (a bound that asks nothing) is written as null: JSON has no infinity
        "slack_split": {
            b.name: {"need": need[b], "share": [x if math.isfinite(x) else None for x in shares[b]]}
            for b in vocab.TEAM_BOUNDS
        },
    }


def _robot_mask(p, slack: dict):
    """Robot part ``p``'s mask with ``slack`` of each team bound (on its team-value scale) as its own."""
    own = {b: b.share(p.values.value_for(b), slack[b], 1) for b in vocab.TEAM_BOUNDS}
    d = p.amdp.domain.with_constraints(c1=min(1.0, own[vocab.C1]), c3=max(0.0, own[vocab.C3]))
    return derive_mask(p.amdp, p.plan, vocab.CERTIFIED, domain=d)


def _spent(b: vocab.Bound, p, mask) -> float:
    """What ``mask``'s worst case spends of team bound ``b`` beyond robot part ``p``'s plan."""
    return b.team_value(mask.worst.value_for(b)) - b.team_value(p.values.value_for(b))


def fair_shares(need: list[float], slack: float) -> list[float]:
    """Max-min fair shares of ``slack`` by ``need`` (all of one sign, the slack's): each robot
    gets ``min(need, level)``, the level such that the shares use the whole slack; when the
    needs fit, each gets its need and an equal part of what is left. An infinite slack (a bound
    that asks nothing) is every robot's."""
    if not need:
        return []
    if math.isinf(slack):
        return [slack] * len(need)
    sign = -1.0 if slack < 0 else 1.0
    mag = [max(0.0, sign * x) for x in need]
    total = abs(slack)
    if sum(mag) <= total:
        rest = (total - sum(mag)) / len(mag)
        return [sign * (x + rest) for x in mag]
    level, left, todo = max(mag), total, sorted(mag)
    for j, x in enumerate(todo):  # raise the level until the next need is above it
        if x * (len(todo) - j) >= left:
            level = left / (len(todo) - j)
            break
        left -= x
    shares = [min(x, level) for x in mag]
    scale = min(1.0, total / sum(shares)) if sum(shares) > 0 else 1.0  # rounding never hands out more than the slack
    return [sign * x * scale for x in shares]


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
