"""The rig: building it in one process (``inprocess``, ``build``), launching it as one
process per node (``launcher``, ``external``, ``secure``); ``run`` is the one way to run
a scenario, in every mode, with its ``options``."""
