"""Errors that name the user's mistake."""


class ConfigError(ValueError):
    """A bad option or input: the message names the option and the allowed values; the CLI prints it as one
    line and exits with status 2."""


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the message names the step and the checkpoint written."""


class RunStopped(KeyboardInterrupt):
    """A run stopped on request (SIGTERM, Ctrl-C) at the end of an iteration, its checkpoint written: the
    message names the step and how to resume; ``signum`` is the signal (the CLI exits with 128 + it). A
    KeyboardInterrupt, so that whatever stops on Ctrl-C stops on it too."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class CheckpointNotWritten(RuntimeError):
    """A checkpoint could not be written (a full disk, a read-only folder): the message names the file, the
    reason, the run directory and its last good checkpoint; no temporary file is left behind. The CLI prints
    it as one line and exits with status 1."""


class RunsFailed(RuntimeError):
    """Some runs of a comparison exited with an error; the message names them and their logs."""


def check_positive(values: dict[str, float]) -> None:
    """ConfigError for the first option (flag -> value) that is not > 0 (NaN included)."""
    for name, value in values.items():
        if not value > 0:
            raise ConfigError(f"{name} must be positive (got {value})")


def check_positive_fields(cfg, prefix: str, names: tuple[str, ...]) -> None:
    """:func:`check_positive` for the fields ``names`` of a config, each named ``--{prefix}.{field-name}``."""
    check_positive({f"--{prefix}.{name.replace('_', '-')}": getattr(cfg, name) for name in names})


def check_non_negative(values: dict[str, float]) -> None:
    """ConfigError for the first option (flag -> value) that is negative (or NaN)."""
    for name, value in values.items():
        if not value >= 0:
            raise ConfigError(f"{name} must be zero or positive (got {value})")


def check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    """ConfigError unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ConfigError(f"{name} must be one of {', '.join(allowed)} (got {value!r})")
