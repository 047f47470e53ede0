"""Offline work: the closed-loop simulation, log replay, benchmarks and the paper's batch."""
