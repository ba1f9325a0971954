"""Starting the stack: `run` (one service), `up` (all of them), summaries."""
