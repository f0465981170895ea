"""2D laser simulator with ground truth: polygon worlds, ray casting, routes,
wheel odometry, moving objects, and streaming writers (CARMEN, ROS1 bag, TUM).

``world`` -> ``raycast`` -> ``motion`` -> ``scenario`` (the simulation loop) -> ``writer``.
"""

from .scenario import ScenarioConfig, SimFrame, Simulator, load_scenario, shipped_scenarios

__all__ = ["ScenarioConfig", "SimFrame", "Simulator", "load_scenario", "shipped_scenarios"]
