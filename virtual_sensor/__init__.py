"""Real-time engine model (RTM) with a Kalman tuner: virtual copies of the measurements."""
