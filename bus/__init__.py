"""What every node shares: signal names, message schemas, keys, codec, session, node runner."""
