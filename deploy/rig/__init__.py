"""The rig: building it in one process (``inprocess``, ``build``), launching it as one
process per node (``launcher``, ``netns``, ``external``, ``secure``)."""
