"""Best-arm policies (SPEC §6): see :mod:`.base` for the protocol and ``docs/policies.md``.

Registered API names: ``uniform``, ``successive_elimination``,
``anytime_elimination``, ``lucb``, ``lucb_betting``, ``eb_tc``, ``top_two_thompson``,
``sequential_halving``.
"""

from graspbandit.service.policies.base import (
    RECOMMENDATION_RULES,
    REWARD_SLACK,
    Policy,
    arm_table,
    get_policy_class,
    in_reward_range,
    make_policy,
    policy_names,
    register,
    restore_policy,
)
from graspbandit.service.policies.bounds import Bound, EmpiricalBernstein, NormalBound
from graspbandit.service.policies.elimination import AnytimeElimination, SuccessiveElimination
from graspbandit.service.policies.halving import SequentialHalving
from graspbandit.service.policies.lucb import LUCB
from graspbandit.service.policies.tc import EBTC, LUCBBetting
from graspbandit.service.policies.top_two import TopTwoThompson
from graspbandit.service.policies.uniform import Uniform

DEFAULT_POLICY = "top_two_thompson"
"""The policy a job gets when it names none (chosen by the benchmark, docs/policies.md)."""

__all__ = [
    "DEFAULT_POLICY",
    "EBTC",
    "LUCB",
    "RECOMMENDATION_RULES",
    "REWARD_SLACK",
    "AnytimeElimination",
    "Bound",
    "EmpiricalBernstein",
    "LUCBBetting",
    "NormalBound",
    "Policy",
    "SequentialHalving",
    "SuccessiveElimination",
    "TopTwoThompson",
    "Uniform",
    "arm_table",
    "get_policy_class",
    "in_reward_range",
    "make_policy",
    "policy_names",
    "register",
    "restore_policy",
]
