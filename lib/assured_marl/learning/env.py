"""Stage 3's lower-level world: the patrol simulator as a PettingZoo ``ParallelEnv``.

=================== =====================================================================
Import              ``from assured_marl.learning.env import make_env``
Actions             Discrete
Parallel API        yes
Manual control      no
Agents              ``agents = ["robot_1", ..., "robot_n"]`` (the domain's ``robots.count``)
Action shape        ``Discrete(1 + len(domain.moves))``
Action values       0: wait; ``k``: take ``domain.moves[k - 1]`` (from the robot's room)
Observation shape   ``{"observation": MultiDiscrete(3 + rooms), "action_mask": MultiBinary(actions)}``
Observation values  see "Observation" below
Reward              the paper's, to the robot that arrives (see "Reward")
Arguments           ``make_env(domain_path, mask=None, reward=RewardConfig())``
=================== =====================================================================

It is built from the same domain file as the AMDP and is richer in every way the file's
``simulator`` section documents:

* travel time is log-normal around ``length / speed`` (the hallway's own speed where
  ``hallway_speed`` gives one);
* a move drains ``energy x f`` battery, where ``f`` is log-normal around
  ``energy_mean_fraction`` and capped at 1: the AMDP charges the worst case ``energy``;
* a pass through a radioactive room exposes the robot for a log-normal time around Table 1's
  time for its (entry, exit) pair; damage is a hazard on that exposure,
  ``P(damage) = damage_per_risk x risk x T / time``, so its expectation is the AMDP's, and the
  pass's risk is ``risk x T / time``, whose expectation is Table 1's risk;
* what the abstraction leaves out, in time: a fixed delay per hallway (``hallway_delay``: a
  door, a lift), an inspection of ``inspection[room]`` seconds on an arrival that serves a
  visit (the visit counts, and the robot decides again, when it is done), and hallways that take
  one robot at a time (``single_file``: a robot waits in its room, first come first served,
  while another is in it; a robot leaving a radioactive room never waits);
* decisions are asynchronous: a robot chooses its next move when it reaches a patrol point (a
  room) and has inspected it, while the others are still travelling;
* each room's idleness (seconds since its last visit) is tracked, with every visit's time
  (:mod:`.patrol_measures`).

**Time only.** The delays, speeds, inspections and queues change *when* things happen, never
battery, faults, damage or exposure, so the AMDP, which has no time, and every bound Storm
verified on it stay sound. Each robot draws from its own random stream (spawned from the
episode's seed), and a move's draws (travel-time noise, battery fraction, exposure, fault,
damage) are made when it is committed, from that stream, with distributions that depend on the
move and the entry hallway only. The new parameters add deterministic seconds (a delay, a
queue's wait, an inspection) and draw nothing, so a robot's sequence of battery uses,
exposures, risks and failures is a function of its own sequence of moves. Timing can change
which robot decides first, and so which sequence of committed moves happens, but every such
sequence is a run of the AMDP's interleaving semantics, and Storm's worst case is over every
scheduler inside the mask, every interleaving included. No parameter lengthens a stay inside a
radioactive room: a radioactive room takes no inspection (the domain loader refuses one, as
Table 1's time is the stay) and a robot never queues there.

**Actions.** Agent ``robot_i`` has ``Discrete(1 + len(domain.moves))``: 0 is *wait* and ``k``
is ``domain.moves[k - 1]``. A robot that is travelling may only wait; a deciding robot given an
action outside its mask idles for ``WAIT_SECONDS`` instead (and ``infos`` says so). When several robots reach
decision points at once, one decides per step (the lowest index first), so the sequence of
committed moves is exactly a run of the AMDP's interleaving semantics.

**Abstraction.** :meth:`PatrolEnv.abstract_state` maps the low-level state to the AMDP state
after every *committed* move (a travelling robot counts as at its destination). A verified mask
from stage 2 is looked up there and becomes each robot's ``action_mask``; with no mask, every
physically possible move is allowed, including moves into rooms whose visits are done.

**Observation.** Each agent sees ``[room, entry hallway, needs visits of room 0, ..., most
idle room]``, each a quantity a patrol robot has on board or from its team's shared log:

============================ =================================================================
field                        where a real patrol robot gets it
============================ =================================================================
``room``                     its own localisation (the room it last reached; 0 once its
                             battery is empty); a robot on its way reports the room it left
``entry hallway``            its own route log: the hallway (index + 1 in ``domain.hallways``)
                             it entered the radioactive room it is in by; 0 outside one or
                             while travelling
``needs visits of room k``   the team's shared inspection log: 1 while room ``k`` has had
                             fewer than ``mission.visits`` inspections. Under a compositional
                             mask, its own work order instead: 1 while room ``k`` is in its
                             share and it has made fewer than its quota of visits there
``most idle room``           the same log's visit times: 1 + the id of the room that needs
                             visits and was visited longest ago (ties: lowest id); 0 if none
============================ =================================================================

Nothing in it names the answer: not the mask, the plan's moves, the AMDP state, the other
robots' positions or batteries, nor any time or cost. Under a compositional mask the flags do
carry the assignment stage 2 made (which rooms the robot serves, and how often), as a
dispatcher's work order would; its moves, and the rooms it may pass through on the way, are
left to the mask and the learner. A learner without a share (unconstrained) sees the team's
flags, and ``work_order=False`` keeps them under a compositional mask too (the shield does so
for tables learned without one); the ``action_mask`` is the verified mask's row
(or every physically possible move). The full visit counts, idleness, battery and the
abstract state are in ``infos``, for measurement only; the flags keep a learner's table small.

**Episodes end** on success (every room has its visits and no robot is in a radioactive room),
a navigation fault, radiation damage, every robot's battery running empty, a deadlock, or the
time limit (truncation). A robot whose battery runs empty during a move stops there, short of
the room, and is out for the rest of the episode (a C2 violation); the others carry on.

**Reward** (the paper's, with its free numbers fixed here), to the robot that makes a visit. At
a room that still needs visits: the room's idleness relative to the most idle room's (1 for the
most neglected room; relative, so that wasting time never raises it) plus
``battery_bonus x (1 - used / worst_case_energy_of_the_dearest_move)``, more for a cheaper move.
A move that serves no visit earns only the battery part without the bonus,
``-battery_bonus x used / worst_case_energy_of_the_dearest_move``, so wandering never pays. A
robot whose battery runs out gets ``failure_penalty``, and so does every robot when the mission
fails (``RewardConfig.failure_credit`` can give that penalty to the failing robot alone).
"""

from __future__ import annotations

import heapq
import math
import operator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from assured_marl import vocabulary as vocab
from assured_marl.domain import Domain, Move
from assured_marl.domain_loader import load_domain
from assured_marl.learning.mask_table import MaskTable


@dataclass(frozen=True)
class RewardConfig:
    """The learners' reward.

    Attributes:
        battery_bonus: Weight of the battery term: a move that serves a visit earns
            ``battery_bonus x (1 - used / dearest move)``, any other move costs
            ``battery_bonus x used / dearest move``.
        failure_penalty: Reward to every robot when the mission fails, and to a robot whose
            battery runs out.
        failure_credit: Who gets ``failure_penalty`` when the mission fails: ``"team"``, every
            robot; ``"robot"``, only the robot whose own move failed (a navigation fault or
            radiation damage), or for a deadlock or every battery empty, the first robot whose
            battery ran out (which has had its own penalty too); every robot for a failure no
            robot caused (a deadlock with every battery left).
            With many independent learners a penalty for another robot's fault is noise in a
            robot's Q-values (README, "Scale": the 12-room team learns only with ``"robot"``).
    """

    battery_bonus: float = 0.5
    failure_penalty: float = -10.0
    failure_credit: str = "team"

    def __post_init__(self):
        if self.failure_credit not in FAILURE_CREDITS:
            raise ValueError(
                f"RewardConfig.failure_credit: must be one of {', '.join(FAILURE_CREDITS)} (got {self.failure_credit!r})"
            )


FAILURE_CREDITS = ("team", "robot")


_STALE = object()
WAIT_SECONDS = 10.0
"""How long a robot idles when it is given an action outside its mask (PettingZoo's API tests
sample actions without masks; masked learners never do this)."""


def draw_move(
    rng: np.random.Generator, domain: Domain, m: Move, exposure_row=None, fault: float | None = None
) -> tuple[float, float, float, float, str | None]:
    """One traversal of ``m`` in the simulator: ``(duration, energy, exposure, risk, failure)``.

    ``exposure_row`` is the Table-1 row of the pass when ``m`` leaves a radioactive room;
    ``fault`` the move's fault probability, if already known. ``duration`` is the time inside
    the radioactive room (``exposure``) plus the noisy travel time at the hallway's speed; the
    fixed delays, queues and inspections are added by the simulator, and no draw depends on
    them (module docstring, "Time only").
    """
    sim = domain.simulator
    duration = sim.traversal_seconds(m.via, m.length) * _lognormal(rng, sim.travel_sigma)
    energy = m.energy * min(1.0, sim.energy_mean_fraction * _lognormal(rng, sim.energy_sigma))
    exposure = risk = p_damage = 0.0
    if exposure_row is not None:
        exposure = exposure_row.time * _lognormal(rng, sim.exposure_sigma)
        risk = exposure_row.risk * exposure / exposure_row.time
        p_damage = min(1.0, float(domain.damage_per_risk) * risk)
        duration += exposure
    failure = None
    if rng.random() < (float(domain.fault_probability(m)) if fault is None else fault):
        failure = "fault"
    elif p_damage > 0.0 and rng.random() < p_damage:
        failure = "damage"
    return duration, energy, exposure, risk, failure


def _lognormal(rng: np.random.Generator, sigma: float) -> float:
    """A log-normal factor with mean 1."""
    return math.exp(sigma * rng.standard_normal() - 0.5 * sigma * sigma) if sigma > 0 else 1.0


class PatrolEnv(ParallelEnv):
    """The patrol simulator (see the module docstring)."""

    metadata = {"name": "patrol_v0", "render_modes": []}

    def __init__(
        self,
        domain: Domain,
        mask: MaskTable | None = None,
        reward: RewardConfig | None = None,
        work_order: bool | None = None,
    ):
        self.domain = domain
        self.mask = mask
        if work_order not in (None, True, False):
            raise TypeError(f"PatrolEnv: work_order must be None, True or False (got {work_order!r})")
        self.work_order = work_order
        self.reward_config = reward or RewardConfig()
        self.possible_agents = [f"robot_{i}" for i in range(1, domain.robots + 1)]
        self.agents: list[str] = []
        self.moves: tuple[Move, ...] = domain.moves
        self.n_actions = 1 + len(self.moves)
        self._from = {r: tuple(k + 1 for k, m in enumerate(self.moves) if m.src == r) for r in domain.room_ids}
        self._rooms = domain.room_ids
        self._room_pos = {r: j for j, r in enumerate(self._rooms)}
        self._rad = set(domain.radioactive)
        self._hall = {h: j + 1 for j, h in enumerate(domain.hallways)}
        self._exposure = {(e.room, self._hall[e.entry], e.exit): e for e in domain.exposures}
        self._order = vocab.state_variables(domain.robots, domain.room_ids, bool(domain.radioactive))
        # the abstract state's values as the simulator holds them (destinations, counters,
        # ``failed``, entries), permuted into Storm's variable order by one call
        held = [vocab.robot_var(i + 1) for i in range(domain.robots)]
        held += [vocab.visits_var(k) for k in domain.room_ids] + [vocab.FAILED]
        held += [vocab.entry_var(i + 1) for i in range(domain.robots)] if domain.radioactive else []
        self._to_storm_order = operator.itemgetter(*(held.index(v) for v in self._order))
        self._max_energy = max(m.energy for m in self.moves)
        drift = domain.simulator.fault_factor
        self._fault = {m: min(1.0, drift * float(domain.fault_probability(m))) for m in self.moves}
        self._mask_cache: dict[tuple, np.ndarray] = {}
        self._allowed_cache: dict[tuple, np.ndarray] = {}
        self._rngs = [np.random.default_rng() for _ in range(domain.robots)]
        sim = domain.simulator
        self._single_file = set(sim.single_file)
        self._obs_space = spaces.Dict(
            {
                "observation": spaces.MultiDiscrete(
                    [max(self._rooms) + 1, len(domain.hallways) + 1] + [2] * len(self._rooms) + [max(self._rooms) + 2]
                ),
                "action_mask": spaces.MultiBinary(self.n_actions),
            }
        )
        self._act_space = spaces.Discrete(self.n_actions)

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Space:
        """The agent's observation space (see the module docstring)."""
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        """``Discrete(1 + moves)``: 0 waits, ``k`` takes move ``k - 1``."""
        return self._act_space

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; every draw comes from ``seed``."""
        self.begin(seed)
        if seed is not None:
            for i in range(len(self.possible_agents)):
                self._act_space.seed(seed + i)
        return self._observations(), self._infos()

    def begin(self, seed: int | None = None) -> None:
        """:meth:`reset` for a loop that reads :meth:`observe` and :meth:`allowed_actions`
        (``run_episode``): the same episode, without the first observations and infos, and
        without reseeding the action spaces, which only their ``sample()`` reads."""
        if seed is not None:
            # one stream per robot: a robot's draws depend on its own moves only, never on timing
            self._rngs = [
                np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(self.possible_agents))
            ]
        d = self.domain
        n = d.robots
        self.agents = list(self.possible_agents)
        self.time = 0.0
        self.room = [d.start] * n  # room reached last (physical)
        self.dest = [d.start] * n  # room after the committed move (abstract)
        self.entry = [0] * n  # entry hallway index while inside a radioactive room (abstract)
        self.travelling = [False] * n
        self.current: list[tuple | None] = [None] * n
        self.battery = [d.battery] * n
        self.out = [False] * n  # battery ran empty: the robot takes no further part
        self.exposure = [0.0] * n
        self.risk = [0.0] * n
        self.visits = {r: 0 for r in self._rooms}
        self.abstract_visits = {r: 0 for r in self._rooms}
        self.own_visits = [{r: 0 for r in self._rooms} for _ in range(n)]  # committed, per robot
        self.last_visit = {r: 0.0 for r in self._rooms}
        self.visit_times = {r: [0.0] for r in self._rooms}  # the start counts as a visit of every room
        self.queued = [0.0] * n  # seconds each robot waited for a single-file hallway
        self._hall_free = {h: 0.0 for h in self._single_file}
        self.decisions = 0
        self.failure: str | None = None
        self._failed_by: int | None = None  # the robot whose own move failed the mission
        self._first_out: int | None = None  # the first robot whose battery ran empty
        self.success = False
        self._events: list[tuple[float, int]] = []
        self._pending = [0.0] * n
        self._earned: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self._ready = [True] * n
        self._changed(abstract=True)

    def step(self, actions: dict):
        """Commit the deciding robot's action and advance the simulation to the next decision."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        decider = self._decider()
        chosen = [int(actions.get(a, 0)) for a in self.possible_agents]
        truncated = self.advance(chosen[decider] if decider is not None else 0)
        if any(a != 0 for i, a in enumerate(chosen) if i != decider):
            self.illegal = True  # ignored: only the deciding robot acts this step
        obs, infos = self._observations(), self._infos()
        rewards = {a: self._pending[i] for i, a in enumerate(self.possible_agents)}
        ended = not self.agents
        terms = {a: ended and not truncated for a in self.possible_agents}
        truncs = {a: truncated for a in self.possible_agents}
        return obs, rewards, terms, truncs, infos

    def deciding_robot(self) -> int | None:
        """The index of the robot that decides this step, or None while every robot is busy."""
        return self._decider()

    def allowed_actions(self, i: int) -> np.ndarray:
        """Robot ``i``'s allowed actions now, ascending: ``np.flatnonzero`` of its ``action_mask``."""
        allowed = self._allowed(i) if self._decider() == i else (0,)
        a = self._allowed_cache.get(allowed)
        if a is None:
            a = self._allowed_cache[allowed] = np.flatnonzero(self.action_mask(i))
        return a.copy()  # the caller's own: a policy may shuffle it

    def advance(self, action: int) -> bool:
        """:meth:`step` without the dictionaries: the deciding robot takes ``action`` (an action
        outside its mask idles it), and the simulation runs to the next decision.

        Learning loops call this, read :meth:`observe` and :meth:`allowed_actions`, and find each
        robot's rewards of the step in ``rewards_earned``; the dynamics are :meth:`step`'s own.

        Returns:
            True if the episode was truncated at the time limit. ``agents`` is empty once the
            episode has ended.
        """
        if not self.agents:
            raise RuntimeError("advance() called on a finished episode; call reset()")
        n = self.domain.robots
        self._pending = [0.0] * n
        self._earned = [[] for _ in range(n)]
        decider = self._decider()
        self.illegal = False
        if decider is not None:
            action = int(action)
            if action in self._allowed(decider):
                self._commit(decider, self.moves[action - 1])
            else:
                self._wait(decider)
            self.decisions += 1
        while not (self.success or self.failure is not None) and self._decider() is None:
            if not self._events:
                self.failure = "deadlock"
                break
            self._arrive()
        truncated = False
        if not self._done() and self.time >= self.domain.simulator.time_limit:
            truncated = True
            self.failure = "time"
        if self._done():
            self._changed()  # who decides was worked out before the end; otherwise it stands
        if self.failure and self.failure != "time":
            culprit = self._culprit()
            for i in [culprit] if culprit is not None else range(n):
                self._earn(i, self.reward_config.failure_penalty)
        if self._done() or truncated:
            self.agents = []
        return truncated

    def _culprit(self) -> int | None:
        """Under ``failure_credit="robot"``, the robot the failed mission is charged to: the one
        whose move faulted or was damaged, else, for a deadlock or every battery empty, the first
        robot whose battery ran out (its rooms could no longer be served); None: every robot."""
        if self.reward_config.failure_credit != "robot":
            return None
        return self._failed_by if self._failed_by is not None else self._first_out

    @property
    def rewards_earned(self) -> list[list[tuple[float, float]]]:
        """Per robot, the ``(time, reward)`` pairs of the last step (``infos["earned"]``)."""
        return self._earned

    @property
    def step_rewards(self) -> list[float]:
        """Per robot, its reward of the last step (``step()``'s ``rewards``)."""
        return self._pending

    def _done(self) -> bool:
        return self.success or (self.failure is not None)

    # ------------------------------------------------------------------ dynamics
    def _decider(self) -> int | None:
        """The robot that decides this step (cached until the state changes)."""
        if self._dec is not _STALE:
            return self._dec
        self._dec = None
        for i, r in enumerate(self._ready):
            if r and self._allowed(i) != (0,):
                self._dec = i
                break
        return self._dec

    def _changed(self, abstract: bool = False) -> None:
        """Forget cached views: who decides (after any event) and the abstract state (after a
        commit)."""
        self._dec = _STALE
        self._allowed_now = [None] * len(self._ready)
        if abstract:
            self._key = None
            self._abstract = None

    def _allowed(self, i: int) -> tuple[int, ...]:
        """Robot ``i``'s allowed actions (cached, as who decides is, until the state changes)."""
        allowed = self._allowed_now[i]
        if allowed is None:
            allowed = self._allowed_now[i] = self._allowed_uncached(i)
        return allowed

    def _allowed_uncached(self, i: int) -> tuple[int, ...]:
        if not self._ready[i] or self.out[i] or self.success or self.failure is not None:
            return (0,)
        physical = self._from[self.room[i]]
        if self.mask is None:
            return physical
        if self.mask.per_robot is not None:
            return self.mask.allowed_for(i, self) or (0,)
        row = self.mask.table.get(self._key if self._key is not None else self.abstract_key())
        if row is None:
            if self._abstract_finished():
                return (0,)  # the committed moves finish the mission: wait for the others to arrive
            return physical  # a state the mask does not list is unrestricted
        return row.get(i + 1, ()) or (0,)

    def _abstract_finished(self) -> bool:
        V = self.domain.visits
        return all(v >= V for v in self.abstract_visits.values()) and not any(r in self._rad for r in self.dest)

    def _commit(self, i: int, m: Move) -> None:
        duration, energy, exposure, risk, failure = draw_move(
            self._rngs[i], self.domain, m, self._exposure.get((m.src, self.entry[i], m.via)), self._fault[m]
        )
        duration += self._queue_and_delay(i, m, exposure, duration - exposure)
        self._ready[i] = False
        self.travelling[i] = True
        self.current[i] = (m, energy, exposure, risk, failure)
        # the abstract state moves at once: this is the AMDP's interleaving of committed moves
        self.dest[i] = m.dst
        self.entry[i] = self._hall[m.via] if m.dst in self._rad else 0
        self.abstract_visits[m.dst] = min(self.abstract_visits[m.dst] + 1, self.domain.visits)
        self.own_visits[i][m.dst] += 1
        self._changed(abstract=True)
        heapq.heappush(self._events, (self.time + duration, i))

    def _queue_and_delay(self, i: int, m: Move, inside: float, travel: float) -> float:
        """Seconds a move takes beyond its drawn duration: the hallway's fixed delay, and the wait
        for a single-file hallway another robot is in. Deterministic, so it draws nothing.

        The robot spends ``inside`` seconds in its room first (its exposure, when it leaves a
        radioactive room), then ``travel`` seconds in the hallway. A robot leaving a radioactive
        room never waits; it still holds the hallway while it is in it.
        """
        sim = self.domain.simulator
        delay = sim.delay(m.via)
        if m.via not in self._single_file:
            return delay
        enter = self.time + inside
        wait = 0.0 if m.src in self._rad else max(0.0, self._hall_free[m.via] - enter)
        self.queued[i] += wait
        self._hall_free[m.via] = max(self._hall_free[m.via], enter + wait + travel + delay)
        return wait + delay

    def _wait(self, i: int) -> None:
        """An action outside the mask: the robot stays put for ``WAIT_SECONDS`` (no battery)."""
        self.illegal = True
        self._ready[i] = False
        self.current[i] = None
        self._changed()
        heapq.heappush(self._events, (self.time + WAIT_SECONDS, i))

    def _arrive(self) -> None:
        t, i = heapq.heappop(self._events)
        self.time = t
        self._changed()
        if self.current[i] is None:  # the end of a wait
            self._ready[i] = True
            return
        if self.current[i][0] == "inspect":  # the end of an inspection: the visit is made now
            _, m, energy = self.current[i]
            self.current[i] = None
            self._visit(i, m, energy, t)
            return
        m, energy, exposure, risk, failure = self.current[i]
        self.travelling[i] = False
        self.current[i] = None
        self.battery[i] -= energy
        self.exposure[i] += exposure
        self.risk[i] += risk
        cfg = self.reward_config
        if failure is not None:
            self.failure = failure
            self._failed_by = i
            return
        if self.battery[i] <= 0.0:
            # it stops short of the room, in the hallway (so never inside a radioactive room)
            self.out[i] = True
            self.room[i] = -1
            self._earn(i, cfg.failure_penalty)
            if self._first_out is None:
                self._first_out = i
            if all(self.out):
                self.failure = "battery"
            return
        self.room[i] = m.dst
        dwell = self.domain.simulator.inspection_seconds(m.dst)
        if dwell > 0 and self.visits[m.dst] < self.domain.visits:
            # the robot inspects before the visit counts; it decides again when it is done
            self.current[i] = ("inspect", m, energy)
            heapq.heappush(self._events, (t + dwell, i))
            return
        self._visit(i, m, energy, t)

    def _earn(self, i: int, reward: float) -> None:
        """Robot ``i`` earns ``reward`` now; ``infos`` says when (a learner that discounts in time
        needs it: one step can run through several events)."""
        self._pending[i] += reward
        self._earned[i].append((self.time, reward))

    def _visit(self, i: int, m: Move, energy: float, t: float) -> None:
        """Robot ``i`` has made a visit of ``m.dst`` at time ``t``: its reward, and the mission's
        progress."""
        cfg = self.reward_config
        used = cfg.battery_bonus * energy / self._max_energy
        if self.visits[m.dst] < self.domain.visits:
            most = t - min(self.last_visit.values())  # subtraction is monotone: the largest t - last
            self._earn(
                i,
                (t - self.last_visit[m.dst]) / most + cfg.battery_bonus - used
                if most > 0
                else cfg.battery_bonus - used,
            )
        else:
            self._earn(i, -used)
        self.visits[m.dst] += 1
        self.last_visit[m.dst] = t
        self.visit_times[m.dst].append(t)
        self._ready[i] = True
        if min(self.visits.values()) >= self.domain.visits and not any(r in self._rad for r in self.room):
            self.success = True

    # ------------------------------------------------------------------ views
    def abstract_state(self) -> dict[str, int]:
        """The AMDP state after every committed move (the abstraction function)."""
        if self._abstract is not None:
            return dict(self._abstract)
        d = self.domain
        v = {vocab.robot_var(i + 1): self.dest[i] for i in range(d.robots)}
        v.update({vocab.visits_var(k): self.abstract_visits[k] for k in self._rooms})
        v[vocab.FAILED] = 0
        if d.radioactive:
            v.update({vocab.entry_var(i + 1): self.entry[i] for i in range(d.robots)})
        self._abstract = v
        return dict(v)

    def abstract_key(self) -> tuple:
        """The abstract state as a tuple in Storm's variable order (cached until the next commit)."""
        if self._key is None:
            held = [*self.dest, *self.abstract_visits.values(), 0]
            if self._rad:
                held += self.entry
            self._key = self._to_storm_order(held)
        return self._key

    def observe(self, i: int) -> tuple:
        """The local features as a tuple: own room, entry hallway, and whether each room still
        needs visits (a robot that is out reports room 0). Under a compositional mask a room
        needs visits *from robot i*: it is in the robot's share and the robot has made fewer
        than its quota of them."""
        now, last = self.time, self.last_visit
        share = self.mask.quota.get(i + 1, {}) if self._observes_work_order() else None
        counts = self.visits if share is None else self.own_visits[i]
        V = self.domain.visits
        flags = []
        most, longest = 0, 0.0
        for r in self._rooms:
            needed = counts[r] < (V if share is None else share.get(r, 0))
            flags.append(int(needed))
            if needed:
                idle = now - last[r]
                if not most or idle > longest or (idle == longest and r + 1 < most):  # ties: lowest id
                    most, longest = r + 1, idle
        return (max(self.room[i], 0), self.entry[i] if not self.travelling[i] else 0, *flags, most)

    def _observes_work_order(self) -> bool:
        """Whether the flags are each robot's own work order: under a compositional mask, unless
        ``work_order`` says otherwise (a table learned on the team's flags is looked up on them)."""
        composed = self.mask is not None and self.mask.per_robot is not None
        return composed if self.work_order is None else self.work_order and composed

    def action_mask(self, i: int) -> np.ndarray:
        """Robot ``i``'s allowed actions now, as PettingZoo's int8 ``action_mask``."""
        allowed = self._allowed(i) if self._decider() == i else (0,)
        m = self._mask_cache.get(allowed)
        if m is None:
            m = np.zeros(self.n_actions, dtype=np.int8)
            m[list(allowed)] = 1
            self._mask_cache[allowed] = m
        return m.copy()

    def _observations(self) -> dict:
        return {
            a: {"observation": np.array(self.observe(i), dtype=np.int64), "action_mask": self.action_mask(i)}
            for i, a in enumerate(self.possible_agents)
        }

    def _infos(self) -> dict:
        idle = {r: self.time - self.last_visit[r] for r in self._rooms}
        abstract = self.abstract_state()
        return {
            a: {
                "battery": self.battery[i],
                "exposure": self.exposure[i],
                "risk": self.risk[i],
                "idleness": idle,
                "abstract_state": abstract,
                "deciding": self._decider() == i,
                "time": self.time,
                "failure": self.failure,
                "success": self.success,
                "illegal_action": getattr(self, "illegal", False),
                "earned": list(self._earned[i]),  # (time, reward) of each reward in this step
            }
            for i, a in enumerate(self.possible_agents)
        }

    def render(self):
        """Nothing to render: the simulator is headless."""
        return None

    def close(self):
        """Nothing to release."""
        pass

    def state(self) -> np.ndarray:
        """Global state: each robot's room and destination, and each room's visit count."""
        return np.array([*self.room, *self.dest, *(self.visits[r] for r in self._rooms)], dtype=np.int64)


def make_env(domain_path: str | Path | Domain, mask=None, **options) -> PatrolEnv:
    """The public entry point: a :class:`PatrolEnv` for a domain file.

    Args:
        domain_path: A domain YAML path (or a loaded :class:`Domain`).
        mask: A ``mask.json`` path, its loaded dict, or a :class:`MaskTable`; None for no mask.
        **options: ``reward`` (a :class:`RewardConfig`) and ``work_order`` (see
            :class:`PatrolEnv`: None follows the mask).
    """
    unknown = sorted(set(options) - {"reward", "work_order"})
    if unknown:
        raise TypeError(f"make_env: unknown option {unknown[0]!r} (use reward, work_order)")
    domain = domain_path if isinstance(domain_path, Domain) else load_domain(domain_path)
    return PatrolEnv(domain, MaskTable.load(domain, mask), options.get("reward"), options.get("work_order"))
