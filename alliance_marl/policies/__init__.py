"""Team policies: ALLIANCE (and, later, L-ALLIANCE, baselines, learned policies).

All of them act on observations only and share :class:`TeamPolicy`'s interface.
"""

from alliance_marl.policies.alliance.policy import AlliancePolicy
from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.registry import list_policies, make_policy, register_policy

__all__ = ["AlliancePolicy", "TeamPolicy", "list_policies", "make_policy", "register_policy"]
