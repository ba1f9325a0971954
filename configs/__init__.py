"""The shipped configuration: robots, scenarios, deployments and CAN protocols (YAML, DBC).

Installed as package data of `wblc_hil.configs` and read through `importlib.resources`
(`wblc_hil.services.config.shipped`), so a wheel install finds them from any directory."""
