"""Robust checks of a compositional mask: each robot's sub-model becomes an interval MDP.

A working robot's mask is checked on the interval MDP of its own sub-domain, which has the
whole domain's rooms, routes and Table 1 (only the robot count and the quota differ), so the
calibration's intervals apply to it as they are. The robots' worst cases compose as the
nominal ones do (:func:`~assured_marl.synthesis.robot_masks.check_composition_mask`):
P(finished) multiplies, risk adds, each robot's battery on every run is its own.

Composing per-robot worst cases is sound, and conservative: nature picks one world ``t`` for the
whole team, while each robot's check lets it pick the worst world for that robot alone, and
``min_t prod_i P_i(t) >= prod_i min_t P_i(t)`` (every ``P_i`` in [0, 1]) and
``max_t sum_i R_i(t) <= sum_i max_t R_i(t)``.
"""

from __future__ import annotations

from assured_marl.abstraction.prism import DEFAULT_MAX_STATES
from assured_marl.domain import Domain
from assured_marl.learning.calibration import Calibration
from assured_marl.synthesis.masks import mask_from_json
from assured_marl.synthesis.robot_masks import composed, working_robots
from assured_marl.synthesis.robust import robust_models, robust_worst_case


def robust_composition_worst_case(
    domain: Domain, cal: Calibration, data: dict, source: str, *, max_states: int | None = DEFAULT_MAX_STATES
) -> tuple[dict, dict[str, bool]]:
    """The robust worst case of a compositional ``mask.json`` over every model in ``cal``'s
    intervals, and :func:`~assured_marl.vocabulary.meets` of it (module docstring)."""

    def each_robot():
        for j, i, sub, states in working_robots(domain, data, source):
            rm = robust_models(sub, cal, max_states=max_states)
            allowed = mask_from_json(rm.point, {"states": states}, f"{source}: robots[{j}]").allowed
            yield i, robust_worst_case(rm, allowed)

    return composed(domain, each_robot())
