"""Planner math (paper sections 4.3, 5, 6.1): LIP, TVR footsteps, uncertainty analysis,
walking state machine, contact weight schedule and swing trajectories. Pure math, no I/O."""
