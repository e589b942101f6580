"""Stage 2, synthesis: a policy that meets C1 to C3, and a mask that Storm verifies.

- :mod:`.verification`: a policy's values and a mask's worst case, checked by Storm;
- :mod:`.occupation`: the occupation-measure LP (HiGHS) behind synthesis;
- :mod:`.column_generation`: :func:`~.column_generation.synthesise`, plans priced by Storm;
- :mod:`.masks`: growing, certifying and refining the mask;
- :mod:`.composition`: the per-robot (compositional) path for teams too large to build jointly,
  with :mod:`.sub_domains` (a robot's share as a domain), :mod:`.assignment` (options and the
  MILP), :mod:`.team_columns` (shares by column generation) and :mod:`.robot_masks`;
- :mod:`.infeasibility`: which bounds cannot be met; :mod:`.pareto`: the risk/energy front;
- :mod:`.config`: :class:`~.config.SynthesisConfig`, without Storm;
- :mod:`.result`: :class:`~.result.Stage2Result`, what stage 2 returns on either path;
- :mod:`.mask_checks`: a mask file checked whole against its domain before Storm checks it;
- :mod:`.policy_files`: ``policy.json`` and the paper's ``rin_rto_id`` lines;
- :mod:`.files`: the output folder's JSON, its one writer and its one reader;
- :mod:`.pipeline`: stage 2 end to end, on whichever path fits.
"""
