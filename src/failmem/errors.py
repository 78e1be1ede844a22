"""Errors that name the user's mistake."""


class ConfigError(ValueError):
    """A bad option or input: the message names the option and the allowed values; the CLI prints it as one
    line and exits with status 2."""


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the message names the step and the checkpoint written."""


class RunsFailed(RuntimeError):
    """Some runs of a comparison exited with an error; the message names them and their logs."""
