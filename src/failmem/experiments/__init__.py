"""The paper's experiments as runnable specs."""
