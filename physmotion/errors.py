"""Errors a user can act on: each message names the file, the field and the fix."""

from collections.abc import Callable, Iterable, Mapping
from typing import Any


class InputError(ValueError):
    """Bad user input (a data file, a sample sheet, a config value)."""


class ConfigError(InputError):
    """The workflow config does not match workflow/schemas/config.schema.yaml (or a value the
    schema cannot check, such as an evaluation rate, does not fit)."""


def reject_unknown_keys(given: Iterable[str], known: Iterable[str], section: str) -> None:
    """Raise InputError naming the keys of ``given`` that ``known`` lacks (config ``section``)."""
    known = list(known)
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise InputError(
            f"{section}: unknown config key(s) {', '.join(unknown)} "
            f"(known: {', '.join(sorted(known))})"
        )


def check_values(
    cfg: Mapping[str, Any], checks: Mapping[str, Callable[[Any], bool]], section: str
) -> None:
    """Raise InputError naming ``section.key`` for the first value its check rejects or cannot
    read (a string where a number belongs, ``None``...)."""
    for key, ok in checks.items():
        try:
            valid = bool(ok(cfg[key]))
        except (TypeError, ValueError):
            valid = False
        if not valid:
            raise InputError(f"config {section}.{key}: invalid value {cfg[key]!r}")
