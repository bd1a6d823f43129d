"""Running the rig: command line, run modes (inprocess, lockstep, realtime), launcher, tools."""
