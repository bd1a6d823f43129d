"""Outside tools for a running rig: inject, monitor, record, report, replay."""
