"""Stage 2, synthesis: a policy that meets C1 to C3, and a mask that Storm verifies.

- :mod:`.verification`: a policy's values and a mask's worst case, checked by Storm;
- :mod:`.occupation`: the occupation-measure LP (HiGHS) behind synthesis;
- :mod:`.column_generation`: :func:`~.column_generation.synthesise`, plans priced by Storm;
- :mod:`.masks`: growing, certifying and refining the mask;
- :mod:`.mask_checks`: a mask file checked whole against its domain before Storm checks it;
- :mod:`.composition`: the per-robot (compositional) path for teams too large to build jointly;
- :mod:`.policy_files`: ``policy.json`` and the paper's ``rin_rto_id`` lines;
- :mod:`.pipeline`: stage 2 end to end, its result and its output folder.
"""
