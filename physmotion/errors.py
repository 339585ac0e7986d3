"""Errors a user can act on: each message names the file, the field and the fix."""


class InputError(ValueError):
    """Bad user input (a data file, a sample sheet, a config value)."""
