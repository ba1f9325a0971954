"""What every process shares: the Service base and its runners, the transport (Zenoh or
in-process), key expressions, MCAP I/O."""
