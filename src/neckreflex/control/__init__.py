"""Plant-agnostic neural control scheme (numpy only; never imports a physics engine)."""

from neckreflex.control.config import MODES, ControllerConfig
from neckreflex.control.controller import (
    OUTPUTS,
    ControllerState,
    ReflexController,
    gravity_opposing_alpha_deg,
)
from neckreflex.control.parts import GROUPS, UNCONTROLLED, PartTable, default_parts, group_names
from neckreflex.control.tuning import TuningTable

__all__ = [
    "GROUPS",
    "MODES",
    "OUTPUTS",
    "UNCONTROLLED",
    "group_names",
    "ControllerConfig",
    "ControllerState",
    "PartTable",
    "ReflexController",
    "TuningTable",
    "default_parts",
    "gravity_opposing_alpha_deg",
]
