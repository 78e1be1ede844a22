"""Errors that name the user's mistake."""


class ConfigError(ValueError):
    """A bad option or input: the message names the option and the allowed values; the CLI prints it as one
    line and exits with status 2."""


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the message names the step and the checkpoint written."""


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
