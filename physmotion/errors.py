"""Errors a user can act on: each message names the file, the field and the fix."""

from collections.abc import Iterable


class InputError(ValueError):
    """Bad user input (a data file, a sample sheet, a config value)."""


def reject_unknown_keys(given: Iterable[str], known: Iterable[str], section: str) -> None:
    """Raise InputError naming the keys of ``given`` that ``known`` lacks (config ``section``)."""
    known = list(known)
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise InputError(
            f"{section}: unknown config key(s) {', '.join(unknown)} "
            f"(known: {', '.join(sorted(known))})"
        )
