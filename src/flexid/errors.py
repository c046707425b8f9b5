"""flexid's own errors. Each names the file, channel or setting at fault and what was expected."""


class FlexidError(Exception):
    """Base class: anything flexid raises on bad input."""


class ChannelError(FlexidError):
    """An unknown, misspelt or missing channel, or an inconsistent channel set."""


class SortieFileError(FlexidError):
    """A sortie file that cannot be read as written: not MCAP, truncated, corrupted, inconsistent."""

    def __init__(self, path, problem: str, hint: str | None = None):
        self.path = str(path)
        self.problem = problem
        message = f"{self.path}: {problem}"
        if hint:
            message += f" ({hint})"
        super().__init__(message)


class FlightLogError(FlexidError):
    """A user's flight log (a PX4 ULog) that cannot be read: not one, or corrupted."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ConfigError(FlexidError):
    """A setting that cannot work, caught before any work starts."""


class MissingChannelsError(SortieFileError):
    """A readable sortie file that lacks topics or channels a channel set needs."""


class CheckpointError(FlexidError):
    """A file that cannot be loaded as a flexid-train checkpoint: not one, truncated, holding
    objects the safe loader refuses, or lacking what a run needs (its config, its normalization)."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
