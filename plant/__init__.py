"""The "real" engine: component model, fuel actuator, sensors on two channels, faults, scenarios."""
