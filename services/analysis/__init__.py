"""Offline tools: review of a log, scenario checks, sweeps, experiments, the truth-state
closed loop, the uncertainty report."""
