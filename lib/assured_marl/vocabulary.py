"""Every name the AMDP exports, every PCTL property the code checks, and the one test of C1 to C3.

The PRISM writer, Storm's side, the simulator and the compositional path all spell the model's
names through this module, so a renamed variable or reward changes in one place. It imports
nothing from Storm, so the command line and the simulator can use it cheaply.

======================  ==================================================================
name                    meaning in the PRISM model
======================  ==================================================================
``r{i}``                room of robot ``i`` (1-based)
``v{k}``                visits counted in room ``k``, capped at the room's quota
``e{i}``                hallway robot ``i`` entered a radioactive room by (0 outside one)
``failed``              the mission has failed (a bool; also a label)
``visit{a}_{b}_{i}``    robot ``i`` moves from room ``a`` to room ``b`` (a via suffix for
                        parallel hallways)
``stuck``               no robot can move (sub-models with quotas only)
``"finished"``          label: every room has its visits and no robot is in a radioactive room
``"done"``              label: finished or failed; every reward is accumulated until it
``"energy"``            reward: battery used by the whole team; ``"energy_{i}"`` by robot ``i``
``"risk"``              reward: joint risk (Table 1); ``"risk_{i}"`` robot ``i``'s share
``"fail"``              reward: probability that a move ends the mission in failure
======================  ==================================================================
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

TOLERANCE = 1e-9
"""The one slack used when a computed value is compared with a bound (C1 to C3, battery budgets):
Storm solves to 1e-10 and HiGHS to about 1e-9, so values equal to a bound may land either side."""

NEGLIGIBLE = 1e-12
"""A probability or weight at or below this is zero (the support of a randomised policy)."""

CERTIFIED = "certified"
"""The mask mode that admits anything the run certificate allows (see :data:`MASK_MODES`)."""

MASK_MODES = ("support", "partition", CERTIFIED)
"""How a mask may be grown: the policy's support, the paper's partition, or anything certified."""

DEFAULT_MASK_MODE = CERTIFIED
"""The default: it leaves each robot a real choice at about half of its decisions (README)."""

# ----------------------------------------------------------------------------- labels and rewards
FINISHED = "finished"
DONE = "done"
FAILED = "failed"
STUCK = "stuck"
ENERGY = "energy"
RISK = "risk"
FAIL = "fail"
STEPS = "steps"


def energy_reward(robot: int) -> str:
    """Reward name of robot ``robot``'s battery use (1-based)."""
    return f"{ENERGY}_{robot}"


def risk_reward(robot: int) -> str:
    """Reward name of robot ``robot``'s share of the joint risk (1-based)."""
    return f"{RISK}_{robot}"


def energy_rewards(robots: int) -> list[str]:
    """``["energy_1", ..., "energy_n"]``."""
    return [energy_reward(i) for i in range(1, robots + 1)]


# ----------------------------------------------------------------------------- state variables
def robot_var(robot: int) -> str:
    """State variable holding robot ``robot``'s room."""
    return f"r{robot}"


def visits_var(room: int) -> str:
    """State variable counting room ``room``'s visits."""
    return f"v{room}"


def entry_var(robot: int) -> str:
    """State variable holding the hallway robot ``robot`` entered a radioactive room by."""
    return f"e{robot}"


def room_of_visits_var(name: str) -> int:
    """The room id in a visits variable's name (``"v3"`` gives 3)."""
    return int(name[1:])


def state_value(name: str, value) -> int:
    """A state variable's value from a policy or mask file: an integer, or a bool (PRISM's
    ``failed``); anything else (``"3"``, ``1.5``, ``null``) is a ``ValueError`` naming the variable."""
    if isinstance(value, bool) or (isinstance(value, int) and not isinstance(value, bool)):
        return int(value)
    try:
        shown = json.dumps(value)  # as the file spells it: null, "3", 1.5
    except (TypeError, ValueError):
        shown = repr(value)
    raise ValueError(f"{name}: expected an integer or true/false (got {shown[:100]})")


def state_variables(robots: int, rooms: Iterable[int], radioactive: bool) -> list[str]:
    """The joint AMDP's variable names, in the sorted order of Storm's valuations."""
    names = [robot_var(i) for i in range(1, robots + 1)] + [visits_var(k) for k in rooms] + [FAILED]
    if radioactive:
        names += [entry_var(i) for i in range(1, robots + 1)]
    return sorted(names)


# ----------------------------------------------------------------------------- action labels
def action_label(stem: str, robot: int) -> str:
    """Label of the command by which robot ``robot`` takes the move ``stem`` (``"0_1"``)."""
    return f"visit{stem}_{robot}"


def relabel(label: str, robot: int) -> str:
    """The label of the same move taken by robot ``robot`` (a one-robot sub-model's
    ``visit0_1_1`` is robot 3's ``visit0_1_3`` in the joint model)."""
    return action_label(label[len("visit") :].rsplit("_", 1)[0], robot)


def label_robot(label: str) -> int | None:
    """The robot an action label belongs to (``None`` for ``stuck`` and unlabelled choices)."""
    if not label.startswith("visit"):
        return None
    return int(label.rsplit("_", 1)[1])


# ----------------------------------------------------------------------------- PCTL
def _until_done(body: str) -> str:
    return f'{body} [F "{DONE}"]'


def reach(label: str = FINISHED, opt: str = "") -> str:
    """``P{opt}=? [F "label"]``; ``opt`` is ``"max"``, ``"min"`` or ``""`` on a DTMC."""
    return f'P{opt}=? [F "{label}"]'


def total(reward: str, opt: str = "") -> str:
    """``R{"reward"}{opt}=? [F "done"]``: the reward accumulated until the mission ends."""
    return _until_done(f'R{{"{reward}"}}{opt}=?')


def at_least_reach(bound: float | str, label: str = FINISHED) -> str:
    """``P>=bound [F "label"]`` (C1 with ``bound`` = C1's)."""
    return f'P>={bound} [F "{label}"]'


def possibly(label: str = FINISHED) -> str:
    """``P>0 [F "label"]``: some scheduler reaches ``label`` (qualitative, for Storm's dd engine)."""
    return f'P>0 [F "{label}"]'


def at_most_total(reward: str, bound: float | str) -> str:
    """``R{"reward"}<=bound [F "done"]`` (C2 per robot in expectation, C3)."""
    return _until_done(f'R{{"{reward}"}}<={bound}')


def at_most_every_run(reward: str, bound: float | str) -> str:
    """C2 on every run, written as ``R{"reward"}max<=bound (failure-free runs)``: not PCTL, but
    what :func:`~assured_marl.synthesis.verification.worst_case` checks with ``Rmax`` on the
    model whose every choice has its failure-free successor only."""
    return f'R{{"{reward}"}}max<={bound} (failure-free runs)'


def multi(*parts: str) -> str:
    """Storm's multi-objective query over ``parts``."""
    return "multi(" + ", ".join(parts) + ")"


def constraint_properties(robots: int, c1: float, budget: float, c3: float) -> dict[str, str]:
    """C1, C2 per robot and C3 as PCTL, keyed ``C1``, ``C2_1``..., ``C3``."""
    props = {"C1": at_least_reach(c1), "C3": at_most_total(RISK, c3)}
    for i in range(1, robots + 1):
        props[f"C2_{i}"] = at_most_total(energy_reward(i), budget)
    return props


# ----------------------------------------------------------------------------- C1 to C3
def at_least(value, bound: float, slack: float = TOLERANCE):
    """``value >= bound`` up to ``slack`` (elementwise on an array)."""
    return value >= bound - slack


def at_most(value, bound: float, slack: float = TOLERANCE):
    """``value <= bound`` up to ``slack`` (elementwise on an array)."""
    return value <= bound + slack


def _log(p: float) -> float:
    """``log p``, with ``log 0 = -inf`` (a bound C1 = 0 asks nothing)."""
    return math.log(p) if p > 0 else -math.inf


@dataclass(frozen=True)
class Bound:
    """One row of the constraint table (the paper's Table 2): every decision against C1 to C3,
    and every linear-programme row that states one, goes through one of :data:`C1`,
    :data:`C2`, :data:`C3`.

    Attributes:
        name: ``"C1"``, ``"C2"`` or ``"C3"``; C2's keys are per robot, ``"C2_1"``...
        field: The field of the domain's ``constraints`` that states the bound.
        direction: ``">="`` (a lower bound) or ``"<="`` (an upper bound) on the value compared.
        value: What is compared: P(finished), a robot's battery use, or the expected joint risk.
        per_robot: Whether the bound holds for each robot on its own.
        relaxed: The field's value that asks nothing (the bound dropped).
        run_reward: The reward a failure-free run sums for the bound's reading on one run
            (:meth:`run_limit`); C2's is per robot (``"energy_i"``).
        product: Whether the team's value is the product of the robots' (P(all finish), robots
            independent on their own sub-models) rather than their sum (risk) or each robot's
            own (battery).
    """

    name: str
    field: str
    direction: str
    value: str
    per_robot: bool = False
    relaxed: float = 0.0
    run_reward: str = ""
    product: bool = False

    @property
    def lower(self) -> bool:
        """Whether this is a lower bound (``>=``)."""
        return self.direction == ">="

    def bound(self, domain) -> float:
        """The number values are compared with. C2 states the battery that must remain, as a
        fraction of capacity; it is read as a budget of battery use, ``(1 - C2) x capacity``
        per robot (``domain.energy_budget``), in expectation and on every run."""
        return domain.energy_budget if self.per_robot else getattr(domain.constraints, self.field)

    def holds(self, value, bound: float, slack: float = TOLERANCE):
        """``value`` against ``bound`` in this bound's direction, up to ``slack`` (elementwise on
        an array)."""
        return at_least(value, bound, slack) if self.lower else at_most(value, bound, slack)

    def met(self, domain, value):
        """:meth:`holds` against this bound of ``domain``."""
        return self.holds(value, self.bound(domain))

    def key(self, robot: int | None = None) -> str:
        """``meets``'s key: the name, with the robot for C2 (``"C2_1"``)."""
        return f"{self.name}_{robot}" if self.per_robot else self.name

    def shortfall(self, value: float, bound: float) -> float:
        """How far ``value`` is on the wrong side of ``bound`` (negative when it is inside)."""
        return bound - value if self.lower else value - bound

    def worst(self, values: Iterable[float]) -> float:
        """The value of ``values`` furthest towards breaking the bound."""
        return min(values) if self.lower else max(values)

    def tightened(self, bound: float, shortfall: float, margin: float) -> float:
        """``bound`` moved by ``shortfall`` and then ``margin`` to the safe side."""
        return bound + shortfall + margin if self.lower else bound - shortfall - margin

    def row(self, coefficients, bound: float):
        """This bound as a row ``a x <= b`` of a linear programme whose quantity has
        ``coefficients``: ``(a, b)``, negated for a lower bound."""
        return (-coefficients, -bound) if self.lower else (coefficients, bound)

    def interval(self, bound: float) -> tuple[float, float]:
        """This bound as ``lo <= a x <= hi`` (a MILP's constraint): ``(lo, hi)``."""
        return (bound, math.inf) if self.lower else (-math.inf, bound)

    def run_limit(self, domain, robot: int | None = None) -> tuple[str, float]:
        """The bound read on one failure-free run, as an upper limit on :attr:`run_reward`
        summed along it: ``(reward, limit)``. C1's is the failure probabilities summed, at most
        ``1 - C1`` (a union bound on P(fail)); C2's a robot's battery use; C3's the risk."""
        reward = energy_reward(robot) if self.per_robot else self.run_reward
        b = self.bound(domain)
        return reward, (1.0 - b if self.lower else b)

    def team_value(self, value: float) -> float:
        """A robot's value on the scale on which the team's is a sum: ``log`` for a product."""
        return math.log(value) if self.product else value

    def team_bound(self, domain) -> float:
        """:meth:`bound` on :meth:`team_value`'s scale (``log 0 = -inf``: C1 = 0 asks nothing)."""
        b = self.bound(domain)
        return _log(b) if self.product else b

    def share(self, value: float, slack: float, parts: int) -> float:
        """A robot's own bound: its ``value`` given ``1/parts`` of the team's ``slack`` on
        :meth:`team_value`'s scale."""
        return value * math.exp(slack / parts) if self.product else value + slack / parts


C1 = Bound("C1", "c1_finished", ">=", "P(finished)", run_reward=FAIL, product=True)
C2 = Bound("C2", "c2_battery", "<=", "battery used by each robot", per_robot=True, run_reward=ENERGY)
C3 = Bound("C3", "c3_risk", "<=", "expected joint risk", relaxed=math.inf, run_reward=RISK)
BOUNDS = (C1, C2, C3)
"""The constraint table, in the paper's order."""

TEAM_BOUNDS = (C3, C1)
"""The bounds on the team as a whole, which the robots' values compose into (C2 holds for each
robot's own plan), in the order the compositional path's linear programmes write their rows."""


def bound_of(key: str) -> Bound:
    """The :class:`Bound` of a ``meets`` key (``"C2_3"`` gives :data:`C2`)."""
    return next(b for b in BOUNDS if key == b.name or key.startswith(b.name + "_"))


def keyed_bounds(robots: int) -> list[tuple[Bound, int | None]]:
    """``(bound, robot)`` of every key of :func:`meets`, in its order: ``C1``, ``C3``, then
    ``C2_1``... (``robot`` is None for a bound on the team)."""
    team = [(b, None) for b in BOUNDS if not b.per_robot]
    return team + [(b, i) for b in BOUNDS if b.per_robot for i in range(1, robots + 1)]


def upper_rows(domain, *, finished, risk, energy: Sequence) -> list[tuple]:
    """C1 to C3 as rows ``a x <= b`` of a linear programme over P(finished), the risk and each
    robot's energy, whose coefficients are given: ``[(a, b)]`` in :func:`meets`' order."""
    values = {C1.name: finished, C3.name: risk}
    return [
        b.row(energy[i - 1] if b.per_robot else values[b.name], b.bound(domain)) for b, i in keyed_bounds(domain.robots)
    ]


def run_limits(domain) -> tuple[list[str], list[float]]:
    """C1 to C3 read on one failure-free run (:meth:`Bound.run_limit`), in :func:`meets`'
    order: the rewards summed along the run and their upper limits."""
    pairs = [b.run_limit(domain, i) for b, i in keyed_bounds(domain.robots)]
    return [r for r, _ in pairs], [lim for _, lim in pairs]


def within_run_limits(totals, limits):
    """Whether run totals are within their :func:`run_limits` (elementwise on arrays): every
    bound's reading on a run is an upper limit, so one test serves them all."""
    return at_most(totals, limits)


def meets(
    domain,
    *,
    finished: float,
    risk: float,
    energy_expected: Sequence[float] | None = None,
    energy_per_run: Sequence[float] | None = None,
) -> dict[str, bool]:
    """Whether values meet C1 to C3: the one test, used by every stage; it iterates
    :data:`BOUNDS`.

    C2 is read both ways, each only when its values are given: in expectation (the paper's
    reading, ``R{"energy_i"}<=budget``) and on every run (the largest battery use of any
    failure-free run, which is what "battery never falls below" means). ``C2_i`` holds when every
    reading given holds. The keys are ``C1``, ``C3``, then ``C2_1``...
    """
    values = {C1.name: finished, C3.name: risk}
    readings = [r for r in (energy_expected, energy_per_run) if r is not None]
    robots = max((len(r) for r in readings), default=0)
    return {
        b.key(i): all(b.met(domain, r[i - 1]) for r in readings) if b.per_robot else bool(b.met(domain, values[b.name]))
        for b, i in keyed_bounds(robots)
    }


def properties(domain) -> dict[str, str]:
    """PCTL properties of Table 2 in Storm's form (rewards accumulate until ``done``)."""
    c = domain.constraints
    return constraint_properties(domain.robots, c.c1_finished, domain.energy_budget, c.c3_risk)


def multi_objective_query(domain, *, c1: bool = True, c2: bool = True, c3: bool = True) -> str:
    """Storm's numerical multi-objective query: min energy subject to the chosen constraints."""
    p = properties(domain)
    parts = [total(ENERGY, "min")]
    if c1:
        parts.append(p["C1"])
    if c2:
        parts += [p[f"C2_{i}"] for i in range(1, domain.robots + 1)]
    if c3:
        parts.append(p["C3"])
    return multi(*parts)


def prism_properties_file(domain) -> str:
    """A properties file in the form PRISM 4.x accepts: multi-objective queries take only
    cumulative ``[C]`` reward operators (which equal ``[F "done"]`` here, since every reward is
    earned before ``done`` and done states are absorbing)."""
    c = domain.constraints
    b = domain.energy_budget
    c2 = ", ".join(f'R{{"{energy_reward(i)}"}}<={b} [C]' for i in range(1, domain.robots + 1))
    return "\n".join(
        [
            "// Table 2 for PRISM 4.x (Storm accepts these too).",
            f'Pmax=? [ F "{FINISHED}" ]',
            f'R{{"{ENERGY}"}}min=? [ F "{DONE}" ]',
            f'R{{"{RISK}"}}min=? [ F "{DONE}" ]',
            f'multi(R{{"{ENERGY}"}}min=? [C], P>={c.c1_finished} [ F "{FINISHED}" ], {c2}, R{{"{RISK}"}}<={c.c3_risk} [C])',
            f'multi(R{{"{ENERGY}"}}min=? [C], R{{"{RISK}"}}min=? [C])',
            "",
        ]
    )
