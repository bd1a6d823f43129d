"""A rig's message stream: MCAP read and write (``mcap``), the live recorder
(``recorder``), and what a recorded stream says about the transport (``stats``)."""
