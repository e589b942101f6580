"""Mask files read for the simulator: from AMDP state to each robot's allowed move indices.

A joint mask (``mask.json`` from ``assured-marl synthesise``) is keyed by the joint AMDP's state
variables. A compositional mask (``"mode": "composition"``) holds one mask per robot over the
robot's own sub-model state: its room, its entry hallway and the counters of its own rooms. The
simulator looks a robot's allowed moves up here after every committed move.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from assured_marl import vocabulary as vocab
from assured_marl.domain import Domain
from assured_marl.synthesis.files import check_mask_data, read_mask

if TYPE_CHECKING:
    from assured_marl.learning.env import PatrolEnv


class MaskTable:
    """A stage-2 mask as a lookup from AMDP state to each robot's allowed move indices.

    A compositional mask (``"mode": "composition"``) holds one mask per robot over the robot's
    own sub-model state instead: its room, its entry hallway and the counters of its own rooms.
    """

    def __init__(self, domain: Domain, data: dict, source: str = "<mask>"):
        self.order = vocab.state_variables(domain.robots, domain.room_ids, bool(domain.radioactive))
        by_label = {
            vocab.action_label(m.stem, i): (i, k + 1)
            for k, m in enumerate(domain.moves)
            for i in range(1, domain.robots + 1)
        }
        if data.get("domain", domain.name) != domain.name:
            raise ValueError(
                f"{source}: domain: mask is for another domain (got {data.get('domain')!r}, env is {domain.name!r})"
            )
        self.table: dict[tuple, dict[int, tuple[int, ...]]] = {}
        self.per_robot: dict[int, tuple[list[str], dict[tuple, tuple[int, ...]]]] | None = None
        if data.get("mode") == "composition":
            self._load_composition(domain, data, source, by_label)
            return
        for j, row in enumerate(data.get("states", [])):
            try:
                # Storm drops a variable that never changes: ``failed``, where no move can fail
                state = {vocab.FAILED: False, **row["state"]}
                key = tuple(vocab.state_value(v, state[v]) for v in self.order)
            except KeyError as exc:
                raise ValueError(f"{source}: states[{j}].state: missing variable {exc.args[0]!r}") from None
            except ValueError as exc:
                raise ValueError(f"{source}: states[{j}].state.{exc}") from None
            allowed: dict[int, list[int]] = {i: [] for i in range(1, domain.robots + 1)}
            for lab in row.get("allowed", []):
                if lab in by_label:
                    i, k = by_label[lab]
                    allowed[i].append(k)
                elif lab != vocab.STUCK:
                    raise ValueError(f"{source}: states[{j}].allowed: unknown action (got {lab!r})")
            self.table[key] = {i: tuple(v) for i, v in allowed.items()}

    def _load_composition(self, domain: Domain, data: dict, source: str, by_label: dict) -> None:
        self.per_robot = {}
        self.quota: dict[int, dict[int, int]] = {}
        self._keys: dict[int, tuple[list[tuple[int, int]], Callable[[list[int]], tuple]]] = {}
        for j, robot in enumerate(data.get("robots", [])):
            i = int(robot["robot"])
            self.quota[i] = {
                int(k): int(q)
                for k, q in robot.get("quota", {str(k): domain.visits for k in robot.get("rooms", [])}).items()
            }
            rows = robot.get("states", [])
            order = sorted(rows[0]["state"]) if rows else []
            odd = [v for v in order if v not in _READ_FROM_ENV and not _counts_a_room(v, domain)]
            if odd:
                raise ValueError(
                    f"{source}: robots[{j}].states[0].state: not a variable of a robot's sub-model (got {odd[0]!r})"
                )
            table = {}
            for k, row in enumerate(rows):
                try:
                    key = tuple(vocab.state_value(v, row["state"][v]) for v in order)
                except (KeyError, ValueError) as exc:
                    raise ValueError(f"{source}: robots[{j}].states[{k}].state: {exc}") from None
                moves = []
                for lab in row.get("allowed", []):
                    if lab == vocab.STUCK:
                        continue
                    if lab not in by_label or by_label[lab][0] != 1:
                        raise ValueError(f"{source}: robots[{j}].states[{k}].allowed: unknown action (got {lab!r})")
                    moves.append(by_label[lab][1])
                table[key] = tuple(moves)
            self.per_robot[i] = (order, table)
            self._keys[i] = _key_reader(order, self.quota[i])

    def allowed_for(self, i: int, env: "PatrolEnv") -> tuple[int, ...] | None:
        """Robot ``i``'s allowed moves under a compositional mask (``None`` for a joint mask)."""
        if self.per_robot is None:
            return None
        _, table = self.per_robot.get(i + 1, ([], {}))
        if not table:
            return ()  # an idle robot: it owns no rooms
        counters, reorder = self._keys[i + 1]
        own = env.own_visits[i]
        key = reorder([env.dest[i], env.entry[i], 0, *[min(own[k], cap) for k, cap in counters]])
        return table.get(key, ())  # off its mask only once its own rooms are done: it waits

    @classmethod
    def load(cls, domain: Domain, mask) -> "MaskTable | None":
        """A table from a path, a loaded dict or a table (None stays None).

        A file is read by the one reader and checked whole against the domain. A dict is the
        caller's own and is only checked to be a mask: the simulator runs whatever it is given
        (a test's deadlock, a plan's turns), and what may claim C1 to C3 is decided where a mask
        is verified (``verify``, and ``learn``'s check of ``--mask``), not here."""
        if mask is None or isinstance(mask, MaskTable):
            return mask
        if isinstance(mask, (str, Path)):
            return cls(domain, read_mask(mask, domain), str(mask))
        return cls(domain, check_mask_data(mask))

    def __len__(self) -> int:
        return len(self.table)


_READ_FROM_ENV = (vocab.robot_var(1), vocab.entry_var(1), vocab.FAILED)
"""A sub-model's variables the simulator holds as they are: the robot's destination, its entry
hallway and ``failed`` (always 0 in a state that decides); the rest count its own rooms' visits."""


def _counts_a_room(name: str, domain: Domain) -> bool:
    """Whether ``name`` is the visits counter of one of the domain's rooms (``"v3"``)."""
    digits = name[1:]
    return name.startswith("v") and digits.isascii() and digits.isdigit() and int(digits) in domain.room_ids


def _key_reader(order: list[str], quota: dict[int, int]):
    """How :meth:`MaskTable.allowed_for` makes a sub-model state's key: each counter's room with
    its quota (the count is capped there), and the permutation from ``[destination, entry,
    failed, *counters]`` to ``order``."""
    counted = [v for v in order if v not in _READ_FROM_ENV]
    counters = [(vocab.room_of_visits_var(v), quota.get(vocab.room_of_visits_var(v), 0)) for v in counted]
    held = [*_READ_FROM_ENV, *counted]
    picks = [held.index(v) for v in order]
    if len(picks) < 2:  # itemgetter returns a bare value for one index (and needs one)
        return counters, lambda values: tuple(values[j] for j in picks)
    return counters, operator.itemgetter(*picks)
