"""The recorder process: every message into one MCAP."""
