"""The controller lane: one class, two instances (A reads channel 1, B channel 2)."""

from lanes.config import LaneConfig, LaneSettings, load_lane_config
from lanes.lane import Lane, LaneInputs, LaneOutputs
from lanes.law import LIMITERS

__all__ = ["LIMITERS", "Lane", "LaneConfig", "LaneInputs", "LaneOutputs", "LaneSettings",
           "load_lane_config"]
