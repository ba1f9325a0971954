"""wblc-hil control side: configs, robot models, control math, Zenoh services and the CLI."""
