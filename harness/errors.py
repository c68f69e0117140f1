"""Errors a user can cause. The CLI prints them as one line and exits non-zero."""


class ThawError(Exception):
    """A problem with user input (config, paths, arguments) that a person can fix."""


class ConfigError(ThawError):
    """A config key, value or combination is invalid."""


def did_you_mean(name: object, choices, otherwise: str = "", cutoff: float = 0.6) -> str:
    """" (did you mean 'x'?)" for the closest of `choices` to a mistyped `name`, else `otherwise`."""
    import difflib

    near = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=cutoff)
    return f" (did you mean '{near[0]}'?)" if near else otherwise
