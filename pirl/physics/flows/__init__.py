"""The flows: batched Euler–Maruyama steppers of the separation s = x_passive − x_active.

Each flow is one module here holding its config dataclass and its stepper (a
:class:`~pirl.physics.flows.base.Flow` subclass registered with
:func:`~pirl.physics.flows.registry.register_flow`). Everything else in pirl reaches
a flow through the registry and the flow's own attributes and methods, so a new flow
is its module, its YAML under ``conf/flow/`` and its name on the import line below
(or a ``register_flow`` call from another package, with its YAML on Hydra's search path).
"""

from pirl.physics.config import FlowConfig

# importing a flow's module registers it
from pirl.physics.flows import abc, bk, bk_colored, taylor_green  # noqa: F401
from pirl.physics.flows.base import Flow, State, random_directions
from pirl.physics.flows.registry import FLOW_CONFIGS, FLOWS, flow_config, make_flow, register_flow

__all__ = [
    "FLOWS",
    "FLOW_CONFIGS",
    "Flow",
    "FlowConfig",
    "State",
    "flow_config",
    "make_flow",
    "random_directions",
    "register_flow",
]
