"""The registry of flows by name, and building a flow or its config from a name."""

from __future__ import annotations

from pirl.physics.config import FlowConfig
from pirl.physics.flows.base import Flow
from pirl.validation import check_choice

#: Every flow by name (its config's ``name``), in the order of registration.
FLOWS: dict[str, type[Flow]] = {}
#: Every flow's config dataclass by name (the Hydra ``flow`` group's schemas).
FLOW_CONFIGS: dict[str, type[FlowConfig]] = {}


def register_flow(flow: type[Flow]) -> type[Flow]:
    """Register ``flow`` (a :class:`Flow` subclass with ``config_class`` and ``gym_id``)
    under its config's name; a class decorator."""
    name = flow.config_class.__dataclass_fields__["name"].default
    if name in FLOWS and FLOWS[name] is not flow:
        raise ValueError(f"a flow named {name!r} is registered already ({FLOWS[name].__name__})")
    FLOWS[name] = flow
    FLOW_CONFIGS[name] = flow.config_class
    return flow


def flow_config(name: str, **overrides) -> FlowConfig:
    """The validated configuration of flow ``name`` with ``overrides`` applied."""
    check_choice("flow.name", name, FLOWS)
    return FLOW_CONFIGS[name]().replace(**overrides)


def make_flow(flow: str | FlowConfig = "bk_colored", **overrides) -> Flow:
    """Build a flow from its name (with parameter overrides) or from a config."""
    if isinstance(flow, str):
        flow = flow_config(flow, **overrides)
    elif isinstance(flow, FlowConfig):
        flow = flow.replace(**overrides) if overrides else flow
    else:
        raise ValueError(f"flow must be a flow name ({list(FLOWS)}) or a FlowConfig, got {flow!r}")
    check_choice("flow.name", flow.name, FLOWS)
    return FLOWS[flow.name](flow)


def check_known_optimum(flow: FlowConfig, who: str = "agent=optimal") -> None:
    """Raise unless the optimal control of ``flow`` is known (``Flow.has_known_optimum``)."""
    known = [name for name, cls in FLOWS.items() if cls.has_known_optimum]
    if not FLOWS[flow.name].has_known_optimum:
        raise ValueError(
            f"{who} needs a flow whose optimal control is known, flow={'|'.join(known)}; got flow={flow.name!r}"
        )
