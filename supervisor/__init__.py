"""Residuals, thresholds, isolation, classification, lane health and the assignment decision."""
