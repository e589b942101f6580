"""assured-marl: assured multi-agent reinforcement learning with Storm-verified constraints.

The three stages of Riley et al. (ICAART 2021):

1. :func:`build_amdp` turns a :class:`Domain` into an abstract MDP (PRISM text, built by Storm);
2. :func:`synthesise` finds a policy meeting C1 to C3 and :func:`derive_mask` a verified mask;
3. :func:`make_env` and :func:`learn` run independent Q-learners inside that mask.
"""

from .domain import Domain, DomainError, load_domain
from .model import AMDP, CheckError, build_amdp

__all__ = ["AMDP", "CheckError", "Domain", "DomainError", "build_amdp", "load_domain"]
