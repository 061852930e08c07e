"""CLI, scenarios, in-process runner, graph launcher, recorder, bag I/O and analysis of nfodd."""
