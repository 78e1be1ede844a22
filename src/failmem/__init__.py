"""failmem: meta-RL agents that learn to recover from their own failures using a per-task memory bank."""

__version__ = "0.1.0"
