"""Pure numpy core of the NSB formation controller (no messaging, no file I/O).

The names below are loaded from their modules at first use (PEP 562), so that a process
imports only what it uses: an agent, which steps one robot on Python floats, never loads
numpy (``tests/test_agent_lean.py``); a team's host loads it with the first array function.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .controller import ControlInput, Diagnostics, control_step, control_step_one
    from .fuzzy import FuzzySystem, RuleBase, memberships
    from .kinematics import (
        integrate_unicycle,
        twist_to_wheels,
        wheels_to_twist,
        wrap_angle,
    )
    from .metrics import per_robot_table1, team_table1
    from .params import COMPOSITIONS, GAIN_MODES, ControllerParams, RobotParams
    from .scenarios import PAPER_TABLE1, READINGS, SCENARIOS, TABLE1_KEYS, Scenario, get_scenario
    from .sensing import closest_robot, pairwise_distances
    from .shapes import (
        ShapeSchedule,
        ShapeState,
        SlotSet,
        min_slot_spacing,
        shape_state,
        signed_power,
        slot_angles,
        slots,
    )

_HOME = {
    **dict.fromkeys(("ControlInput", "Diagnostics", "control_step", "control_step_one"), "controller"),
    **dict.fromkeys(("FuzzySystem", "RuleBase", "memberships"), "fuzzy"),
    **dict.fromkeys(("integrate_unicycle", "twist_to_wheels", "wheels_to_twist", "wrap_angle"),
                    "kinematics"),
    **dict.fromkeys(("per_robot_table1", "team_table1"), "metrics"),
    **dict.fromkeys(("COMPOSITIONS", "GAIN_MODES", "ControllerParams", "RobotParams"), "params"),
    **dict.fromkeys(("PAPER_TABLE1", "READINGS", "SCENARIOS", "TABLE1_KEYS", "Scenario",
                     "get_scenario"), "scenarios"),
    **dict.fromkeys(("closest_robot", "pairwise_distances"), "sensing"),
    **dict.fromkeys(("ShapeSchedule", "ShapeState", "SlotSet", "min_slot_spacing", "shape_state",
                     "signed_power", "slot_angles", "slots"), "shapes"),
}


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f".{home}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_HOME})


__all__ = [
    "COMPOSITIONS",
    "GAIN_MODES",
    "PAPER_TABLE1",
    "READINGS",
    "SCENARIOS",
    "TABLE1_KEYS",
    "ControlInput",
    "ControllerParams",
    "Diagnostics",
    "FuzzySystem",
    "RobotParams",
    "RuleBase",
    "Scenario",
    "ShapeSchedule",
    "ShapeState",
    "SlotSet",
    "closest_robot",
    "control_step",
    "control_step_one",
    "get_scenario",
    "integrate_unicycle",
    "memberships",
    "min_slot_spacing",
    "pairwise_distances",
    "per_robot_table1",
    "shape_state",
    "signed_power",
    "slot_angles",
    "slots",
    "team_table1",
    "twist_to_wheels",
    "wheels_to_twist",
    "wrap_angle",
]
