"""The controller lane: one class, two instances (A reads channel 1, B channel 2)."""
