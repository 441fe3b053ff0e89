"""Builders that turn a composed config into actor, value, loss and policy."""

from pirl.agents.builders import (
    baseline_phi,
    build_actor,
    build_eval_policy,
    build_loss,
    build_value,
    check_combination,
    prescribed_gain,
    resolve_gamma,
)

__all__ = [
    "baseline_phi",
    "build_actor",
    "build_eval_policy",
    "build_loss",
    "build_value",
    "check_combination",
    "prescribed_gain",
    "resolve_gamma",
]
