"""assured-marl: assured multi-agent reinforcement learning with Storm-verified constraints.

The three stages of Riley et al. (ICAART 2021):

1. :func:`load_domain` reads a domain file and :func:`build_amdp` turns it into an abstract MDP
   (PRISM text, built by Storm);
2. :func:`run_stage2` synthesises a policy meeting C1 to C3 (:func:`synthesise`) and grows a
   verified mask (:func:`derive_mask`) that Storm checks in the worst case;
3. :func:`make_env` is the patrol simulator (a PettingZoo ``ParallelEnv``) and
   :func:`run_experiment` runs independent Q-learners inside the mask; :func:`claims` measures
   the paper's claims and :func:`certify_tables` checks what was learned with Storm.

Every name but the domain's is imported when first used, so that ``import assured_marl`` needs
neither Storm nor PettingZoo, and the simulator runs without Storm.
"""

from importlib import import_module

from assured_marl.domain import Domain, DomainError
from assured_marl.domain_loader import load_domain

_LAZY = {
    "AMDP": ".abstraction.model",
    "CheckError": ".abstraction.model",
    "build_amdp": ".abstraction.model",
    "stage2_for": ".synthesis.pipeline",
    "read_stage2": ".synthesis.files",
    "write_stage2": ".synthesis.files",
    "synthesise": ".synthesis.column_generation",
    "SynthesisConfig": ".synthesis.column_generation",
    "run_stage2": ".synthesis.pipeline",
    "derive_mask": ".synthesis.masks",
    "worst_case": ".synthesis.verification",
    "make_env": ".learning.env",
    "PatrolEnv": ".learning.env",
    "RewardConfig": ".learning.env",
    "QConfig": ".learning.q_learning",
    "ExperimentConfig": ".learning.experiments",
    "run_experiment": ".learning.experiments",
    "claims": ".learning.analysis",
    "mask_freedom_in_simulator": ".learning.analysis",
    "certify_tables": ".learning.certification",
}

__all__ = ["Domain", "DomainError", "load_domain", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'assured_marl' has no attribute {name!r}")
