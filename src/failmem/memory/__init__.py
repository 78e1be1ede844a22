"""The per-task memory bank of past episodes."""

from failmem.memory.bank import ADMIT_RULES, WHEN_FULL_RULES, MemoryBank, MemoryRead

__all__ = ["ADMIT_RULES", "WHEN_FULL_RULES", "MemoryBank", "MemoryRead"]
