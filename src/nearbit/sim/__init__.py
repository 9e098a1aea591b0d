"""The near-bit simulator: scenarios, motion and sensor physics (docs/conventions.md)."""
from .scenario import Scenario, ScenarioError, Segment, load_scenario, scenario_from_dict, shipped_scenarios  # noqa: F401
from .simulate import Truth, simulate  # noqa: F401
