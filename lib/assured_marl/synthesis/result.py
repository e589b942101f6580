"""What stage 2 returns, on either path: one interface the command line, the notebooks and
:mod:`assured_marl.scaling` ask, so that none of them branches on the path.

The joint path's :class:`~assured_marl.synthesis.pipeline.Stage2` and the compositional path's
:class:`~assured_marl.synthesis.composition.Composition` both derive from :class:`Stage2Result`:

==============================  ================================================================
member                          what it is
==============================  ================================================================
``path``                        ``"joint"`` or ``"compositional"``
``domain``                      the domain stage 2 ran on
``status``                      ``"optimal"`` or ``"infeasible"`` (and the joint solver's other
                                statuses)
``feasible``                    whether a policy meeting C1 to C3 was found
``guarantee``                   the mask's worst case (Storm) and ``meets``: ``C1``,
                                ``C2_1``..``C2_n``, ``C3`` from
                                :func:`~assured_marl.vocabulary.meets`, the same keys on both
                                paths
``energy``                      the policy's expected battery use by the team (Storm); None when
                                infeasible
``mask_ok``                     whether every bound of the guarantee holds (None without a mask)
``partition``                   ``{"robot_i": {room: visits}}``: expected visits (joint) or the
                                share (per robot)
``freedom``                     the mask's freedom, one dict per mask (one on the joint path,
                                one per robot)
``certifies_learned_policies``  whether a learned joint policy can be certified beside this
                                result (only the joint path builds the joint model Storm checks
                                it on)
``plan_mask_json()``            the synthesised deterministic plan as a mask, for the plan
                                baseline (None on the compositional path, whose plans are per
                                robot)
``seconds``                     wall time of stage 2
``timings``                     seconds per step
``files()``                     the output folder's files other than ``report.json``
``report()``                    ``report.json``
``summary()``                   the lines ``assured-marl synthesise`` prints
==============================  ================================================================
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from assured_marl.synthesis.files import write_stage2


class Stage2Result:
    """The members both stage-2 paths provide (see the module's table); each path's dataclass
    fills them in."""

    path: ClassVar[str] = ""

    @property
    def mask_ok(self) -> bool | None:
        """Whether the mask's worst case meets every bound (None without a mask)."""
        g = self.guarantee
        return None if g is None else all(g["meets"].values())

    @property
    def energy(self) -> float | None:
        """The policy's expected battery use by the team (Storm); None when infeasible."""
        raise NotImplementedError

    @property
    def certifies_learned_policies(self) -> bool:
        """Whether learned joint policies can be certified beside this result: Storm checks them
        on the joint model, which only the joint path builds (``amdp``)."""
        return self.amdp is not None

    def plan_mask_json(self) -> dict | None:
        """The synthesised deterministic plan as a mask (one choice per state) in the ``mask.json``
        format, for the plan baseline; None without one. The compositional path has none: its
        plans are per robot."""
        return None

    def write(self, outdir: str | Path, *, force: bool = False) -> Path:
        """:func:`~assured_marl.synthesis.files.write_stage2` of this result."""
        return write_stage2(self, outdir, force=force)
