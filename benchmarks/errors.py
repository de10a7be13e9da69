"""The error of a bad run option, shared by the modules that check options."""


class ConfigError(ValueError):
    """A bad run option; the message names it and says what is allowed."""
