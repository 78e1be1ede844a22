"""Placeholder until the training loop lands (issue 3)."""

from failmem.errors import ConfigError


def train_command(argv, prog="failmem train"):
    raise ConfigError("training is not implemented yet")


def bench_train_command(argv, prog="failmem bench train"):
    raise ConfigError("training is not implemented yet")


def evaluate_checkpoint(*args, **kwargs):
    raise ConfigError("training is not implemented yet")
