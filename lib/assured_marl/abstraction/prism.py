"""Stage 1: the abstract MDP (AMDP) of a patrol domain, as PRISM text.

The AMDP's state is each robot's room ``r{i}``, a visit counter ``v{k}`` per room capped at the
required visits, each robot's entry hallway ``e{i}`` while it is inside a radioactive room (so a
pass is charged by its entry *and* exit hallway, as in Table 1), and a ``failed`` flag.

Dynamics, and why:

* Robots move one at a time (interleaving, as in the paper's fragment): in each state the
  scheduler picks one robot and one of its moves.
* A robot can always move on: every move of the map is enabled in every state, at that move's
  energy. A move into a room that still needs visits counts one (the fragment's ``visits1<3``:
  the counter is capped at the target); a move into a room whose visits are done is a pass
  through it, which counts nothing. So no robot can trap itself, and a mission fails only by
  chance (a navigation fault or radiation damage), never as a choice. Passing through the
  radioactive room after its visits are done is the shortcut that makes risk a real trade-off
  against battery. Moves can form cycles, but every move costs battery, so no cycle is free.
* ``finished`` means every counter is at the target *and* no robot is still inside a radioactive
  room, because a patrol that leaves a robot in the reactor is not done.
* Each move fails the mission with the probability of a navigation fault (``length x rate``);
  leaving a radioactive room adds the probability of damage (``damage_per_risk x risk``). These are
  two independent causes of failure, so C1 (P finished) and C3 (expected risk) differ.
* A robot's sub-model on the compositional path (``domain.quota`` set) is the exception: there a
  robot enters only the rooms it serves, and no more often than its share, so that no robot
  spends another's visits; if it can no longer move, ``stuck`` fails its mission. With
  ``domain.pass_through`` it may enter any room instead, and its counters count its own
  visits only (the simulator keeps the same per-robot count), so it can cross rooms it does not
  serve and come back through its own; ``domain.through_rooms``, when set, limits the rooms it
  crosses to that corridor.

All probabilities are written as exact fractions, because Storm's exploration checks reject
decimal literals that do not sum to 1 in floating point. Every identifier in the text is
generated from integer ids and validated hallway names, never from free text.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import NamedTuple

from assured_marl import vocabulary as vocab
from assured_marl.domain import Domain, DomainError, Move


@dataclass(frozen=True)
class Action:
    """What one PRISM action label means.

    Attributes:
        label: The PRISM label, ``visit{src}_{dst}[{via}]_{robot}``.
        robot: Robot number, from 1.
        move: The move.
    """

    label: str
    robot: int
    move: Move

    @property
    def rin_rto_id(self) -> str:
        """The paper's policy line for this action: ``{room in}_{room to}_{robot id}``."""
        return f"{self.move.src}_{self.move.dst}_{self.robot}"


def action_label(move: Move, robot: int) -> str:
    """The PRISM label of robot ``robot`` taking ``move``."""
    return vocab.action_label(move.stem, robot)


def actions(domain: Domain) -> dict[str, Action]:
    """Every movement action of the AMDP, keyed by label."""
    return {
        action_label(m, i): Action(action_label(m, i), i, m) for i in range(1, domain.robots + 1) for m in domain.moves
    }


def _frac(p: Fraction) -> str:
    return str(p.numerator) if p.denominator == 1 else f"{p.numerator}/{p.denominator}"


def _num(x: float) -> str:
    """A float as PRISM reads it: Python's shortest round-trip form, without a trailing ``.0``
    (``2``, ``0.25``, ``1.5e-10``; stripping every trailing zero would turn ``1.5e-10`` into ``1.5e-1``)."""
    return repr(float(x)).removesuffix(".0")


def _hall_index(domain: Domain, via: str) -> int:
    return domain.hallways.index(via) + 1


class Command(NamedTuple):
    """One PRISM command of a robot."""

    label: str
    guard: str  # without the leading !done
    update: str  # on success
    p_fail: Fraction
    move: Move
    entry: str | None  # the entry hallway, for a move out of a radioactive room


def _commands(domain: Domain, robot: int) -> list[Command]:
    rad = set(domain.radioactive)
    out = []
    for m in domain.moves:
        label = action_label(m, robot)
        V = domain.visits_of(m.dst)
        restricted = domain.quota is not None and not domain.pass_through
        if restricted and V == 0:
            continue  # a robot's sub-model (composition) touches only the rooms it owns
        if (
            V == 0
            and domain.quota is not None
            and domain.through_rooms is not None
            and m.dst not in domain.through_rooms
        ):
            continue  # passing through, but only the rooms of its corridor
        upd = [
            f"({vocab.robot_var(robot)}'={m.dst})",
            f"({vocab.visits_var(m.dst)}'=min({vocab.visits_var(m.dst)}+1,{V}))",
        ]
        if m.dst in rad:
            upd.append(f"({vocab.entry_var(robot)}'={_hall_index(domain, m.via)})")
        elif m.src in rad:
            upd.append(f"({vocab.entry_var(robot)}'=0)")
        update = "&".join(upd)
        fault = domain.fault_probability(m)
        if m.src in rad:
            # leaving the hazard is always allowed, except into a room whose visits this robot
            # shares with another and has made its part of: that would spend the other's visits
            shared = restricted and V < domain.visits
            for h in domain.hallways:
                ex = [e for e in domain.exposures if (e.room, e.entry, e.exit) == (m.src, h, m.via)]
                if not ex:
                    continue
                guard = f"{vocab.robot_var(robot)}={m.src} & {vocab.entry_var(robot)}={_hall_index(domain, h)}" + (
                    f" & {vocab.visits_var(m.dst)}<{V}" if shared else ""
                )
                out.append(Command(label, guard, update, fault + domain.damage_probability(ex[0]), m, h))
        else:
            # the joint model lets a robot pass through a finished room (the counter is capped);
            # a compositional sub-model keeps it out of rooms it has no visits left in
            guard = (
                f"{vocab.robot_var(robot)}={m.src}"
                if m.dst in rad or not restricted
                else f"{vocab.robot_var(robot)}={m.src} & {vocab.visits_var(m.dst)}<{V}"
            )
            out.append(Command(label, guard, update, fault, m, None))
    return out


def finished_expression(domain: Domain) -> str:
    """PRISM expression of ``finished``: every counter at its quota and no robot in a radioactive room."""
    parts = [f"{vocab.visits_var(k)}={domain.visits_of(k)}" for k in domain.room_ids]
    parts += [f"{vocab.robot_var(i)}!={k}" for i in range(1, domain.robots + 1) for k in domain.radioactive]
    return " & ".join(parts)


def point_branches(c: Command) -> str:
    """A command's update with its failure branch, as exact point probabilities."""
    return c.update if c.p_fail == 0 else f"{_frac(c.p_fail)}:(failed'=true) + {_frac(1 - c.p_fail)}:{c.update}"


def to_prism(domain: Domain, branches: Callable[[Command], str] = point_branches) -> str:
    """The AMDP as a PRISM program that both Storm and PRISM 4.x accept.

    All state is module-local (PRISM refuses synchronising commands that modify globals).
    ``branches`` writes each command's probabilistic update (the interval MDP of
    :mod:`~assured_marl.abstraction.intervals` writes intervals instead).
    """
    n, V = domain.robots, domain.visits
    top = max(domain.room_ids)
    H = len(domain.hallways)
    lines = [
        f"// Abstract MDP of the patrol domain '{domain.name}', generated by assured-marl.",
        f"// {n} robot(s), {len(domain.rooms)} rooms, {V} visit(s) per room; radioactive rooms: {', '.join(map(str, domain.radioactive)) or 'none'}.",
        "// Regenerate with: assured-marl abstract <domain.yaml> -o <file.prism>",
        "mdp",
        "",
        f"formula finished = {finished_expression(domain)};",
        "formula done = finished | failed;",
    ]
    per_robot = {i: _commands(domain, i) for i in range(1, n + 1)}
    stuck = can_get_stuck(domain)
    for i, cmds in per_robot.items() if stuck else ():
        guards = sorted({c.guard for c in cmds})
        lines.append(f"formula can_move_{i} = " + (" | ".join(f"({g})" for g in guards) or "false") + ";")
    lines += ["", "module plant"]
    for i in range(1, n + 1):
        lines.append(f"  {vocab.robot_var(i)} : [0..{top}] init {domain.start}; // room of robot {i}")
    for k in domain.room_ids:
        Vk = domain.visits_of(k)
        lines.append(
            f"  {vocab.visits_var(k)} : [0..{Vk}] init 0; // visits to room {k} ({domain.room(k).name}), capped at {Vk}"
        )
    if domain.radioactive:
        names = ", ".join(f"{j + 1}={h}" for j, h in enumerate(domain.hallways))
        for i in range(1, n + 1):
            lines.append(
                f"  {vocab.entry_var(i)} : [0..{H}] init 0; // hallway robot {i} entered a radioactive room by ({names}), 0 outside"
            )
    lines.append("  failed : bool init false; // navigation fault or radiation damage" + (" or stuck" if stuck else ""))
    lines.append("")
    for i, cmds in per_robot.items():
        lines.append(f"  // robot {i}")
        for c in cmds:
            m = c.move
            via = f" via {m.via}" + (f", entered by {c.entry}" if c.entry else "")
            body = branches(c)
            lines.append(f"  [{c.label}] !done & {c.guard} -> {body}; // {m.src} -> {m.dst}{via}")
    if stuck:
        can = " | ".join(f"can_move_{i}" for i in range(1, n + 1))
        lines += [
            "",
            "  // no robot can move and rooms still need visits: the plan cannot complete",
            f"  [{vocab.STUCK}] !done & !({can}) -> (failed'=true);",
        ]
    lines += [
        "  // finished and failed are absorbing",
        "  [] done -> true;",
        "endmodule",
        "",
        f'label "{vocab.FINISHED}" = finished;',
        f'label "{vocab.FAILED}" = failed;',
        f'label "{vocab.DONE}" = done;',
        "",
    ]
    lines += _rewards(domain, per_robot)
    return "\n".join(lines)


def _rewards(domain: Domain, per_robot: dict[int, list[Command]]) -> list[str]:
    out = []
    all_moves = [(i, c) for i, cmds in per_robot.items() for c in cmds]
    energy = {c.label: (i, c.move.energy) for i, c in all_moves}
    out.append(f'rewards "{vocab.ENERGY}" // battery used by all robots, worst case per move')
    out += [f"  [{lab}] true : {_num(e)};" for lab, (_, e) in energy.items()] or ["  true : 0;"]
    out += ["endrewards", ""]
    for r in range(1, domain.robots + 1):
        out.append(f'rewards "{vocab.energy_reward(r)}" // battery used by robot {r}')
        out += [f"  [{lab}] true : {_num(e)};" for lab, (i, e) in energy.items() if i == r] or ["  true : 0;"]
        out += ["endrewards", ""]
    risky = [(i, c) for i, c in all_moves if c.entry is not None]
    for name, who in [(vocab.RISK, None)] + [(vocab.risk_reward(r), r) for r in range(1, domain.robots + 1)]:
        what = "joint risk of all robots" if who is None else f"risk of robot {who}"
        out.append(f'rewards "{name}" // {what}: Table 1, charged on leaving a radioactive room')
        if not risky:
            out.append("  true : 0; // no radioactive room")
        for i, c in risky:
            if who is not None and i != who:
                continue
            ex = domain.exposure(c.move.src, c.entry, c.move.via)
            out.append(f"  [{c.label}] {vocab.entry_var(i)}={_hall_index(domain, c.entry)} : {_num(ex.risk)};")
        out += ["endrewards", ""]
    out.append(
        f'rewards "{vocab.FAIL}" // probability that the move ends the mission in failure: P(F failed) = R{{"{vocab.FAIL}"}}[F "done"]'
    )
    fails = [f"  [{c.label}] !done & {c.guard} : {_num(float(c.p_fail))};" for _i, c in all_moves if c.p_fail > 0]
    fails += [f"  [{vocab.STUCK}] true : 1;"] if can_get_stuck(domain) else []
    out += (fails or ["  true : 0; // nothing can fail"]) + ["endrewards", ""]
    return out


def can_get_stuck(domain: Domain) -> bool:
    """Whether a robot can run out of moves: only in a compositional sub-model whose robot
    enters only the rooms it serves (in the joint model, and with pass-through, every move is
    always enabled)."""
    return domain.quota is not None and not domain.pass_through


DEFAULT_MAX_STATES = 3_000_000
"""The largest joint model (estimated states) built by default: Storm's sparse engine builds and
checks the 3-robot plant (about 2.1 M estimated, 595 k actual) in about 80 s and a few GB here;
the next size up, 4 robots (16.8 M estimated), does not finish its numerical queries."""

MAX_HORIZON = 1_000
"""Largest step or reward bound of a bounded property (``F<=N``, ``U[a,b]``, ``C<=N``, ``I=N``)
``check`` starts: Storm runs one pass over the model per step, without a way to stop it, and the
paper's model takes about 8 ms a step (``F<=10000`` ran 85 s); a patrol of the shipped domains
finishes in far fewer steps than 1,000, so a larger bound gives the unbounded property's value."""


class ModelTooLarge(DomainError):
    """The joint model would be too large to build here (one line, naming the cheaper path)."""


def estimated_states(domain: Domain) -> int:
    """An upper estimate of the joint AMDP's reachable states, from the domain alone.

    Each robot is in an ordinary room or in a radioactive room with one of its entry hallways,
    and each room's counter runs from 0 to its quota: ``positions^robots x prod(quota + 1)``.
    It is 1.8 to 4 times the true count on every domain shipped with the project (2.5 on the
    paper's), because counters at 0 and robots in the rooms they count are correlated.
    """
    rad = set(domain.radioactive)
    positions = sum(1 for k in domain.room_ids if k not in rad)
    positions += sum(len({e.entry for e in domain.exposures if e.room == k}) for k in rad)
    counters = math.prod(domain.visits_of(k) + 1 for k in domain.room_ids)
    return positions**domain.robots * counters + 1


def check_model_size(domain: Domain, max_states: int | None) -> None:
    """Refuse, in one line, a joint model whose estimate is above ``max_states`` (None: no limit)."""
    if max_states is None or domain.quota is not None:
        return
    n = estimated_states(domain)
    if n > max_states:
        raise ModelTooLarge(
            f"{domain.source}: robots, rooms: about {n:,} states estimated for the joint model, above --max-states "
            f"{max_states:,}; `assured-marl synthesise` takes the compositional path (one sub-model per robot) for it, "
            "or raise --max-states"
        )
