"""DroneRad: a Gymnasium benchmark for drone-based radioactive source search (core being rebuilt)."""

from drone_rad_env import radiation
from drone_rad_env.dynamics import PlanarQuadrotor, QuadrotorParams
from drone_rad_env.scenarios import PRESETS, Arena, Obstacle, Scenario, ScenarioGenerator, make_preset

__version__ = "0.2.0.dev0"
