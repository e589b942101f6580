"""Stage 3, assured learning: Q-learners inside the verified mask, in a lower-level simulator.

- :mod:`.env`: the patrol simulator, a PettingZoo ``ParallelEnv`` with ``action_mask``;
- :mod:`.mask_table`: reading a mask file into the table the simulator enforces;
- :mod:`.q_learning`: independent tabular Q-learners and one episode of learning;
- :mod:`.experiments`: seeds, conditions and the process pool;
- :mod:`.analysis`: the paper's claims, with confidence intervals;
- :mod:`.certification`: what the learners learned, checked by Storm.
"""
