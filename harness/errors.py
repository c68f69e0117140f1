"""Errors a user can cause. The CLI prints them as one line and exits non-zero."""


class ThawError(Exception):
    """A problem with user input (config, paths, arguments) that a person can fix."""


class ConfigError(ThawError):
    """A config key, value or combination is invalid."""
