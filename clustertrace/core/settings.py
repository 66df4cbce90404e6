"""Typed settings: ``section.key=value`` assignments and their checked values.

One parser for every command line that takes ``--set section.key=value``
(the pipeline's `workflows.config` and the solver's `refsolver.params`) and
one rule for the type of a value, read off the setting's default:

* the text after ``=`` is parsed as a TOML value (``3`` a number, ``true`` a
  boolean, ``[1, 2]`` a list, ``"x"`` a string); text that is not TOML is
  taken as a bare string (``--set run.format=phantom``);
* a value is then checked against the default's type (`coerce`): a float
  setting takes any number (converted to float), an integer setting an
  integral number, a boolean ``true``/``false``, a string a string, a list
  of numbers a list of numbers (converted to floats).  A wrong type is an
  error that names the key, the expected type and an example.

Only the standard library is used here, so that both the solver (layer 2)
and the pipeline (layer 5) can build on it (docs/architecture.md).
"""
from __future__ import annotations

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from .errors import ClustertraceError

__all__ = ["SettingError", "parse_value", "parse_assignment", "parse_assignments",
           "read_sections", "coerce", "type_name"]


class SettingError(ClustertraceError, ValueError):
    """A setting's name or value is invalid (the message names the key)."""


def parse_value(text: str):
    """The value of the text after ``=``: TOML, else a bare string.

    Parameters
    ----------
    text : str
        E.g. ``"3"``, ``"1e-4"``, ``"true"``, ``"[5, 10]"``, ``'"phantom"'``
        or ``"phantom"``.

    Returns
    -------
    object
        The TOML value, or ``text`` stripped when it is not TOML.
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()  # a bare word is a string


def parse_assignment(item: str, *, where="--set", error=SettingError,
                     example="section.key=value"):
    """Split one ``section.key=value`` assignment.

    Parameters
    ----------
    item : str
        The assignment.
    where : str
        Where it comes from (starts the error message).
    error : type
        The exception class to raise (a `SettingError` subclass).
    example : str
        An example shown in the error message.

    Returns
    -------
    tuple
        ``("section.key", value)``, the value parsed by `parse_value`.

    Raises
    ------
    SettingError
        (or ``error``) the item has no ``=`` or its name no ``.``.
    """
    name, sep, text = item.partition("=")
    name = name.strip()
    section, dot, key = name.partition(".")
    if not sep or not dot or not section or not key:
        raise error(f"{where} {item!r}: expected section.key=value, e.g. {example}")
    return name, parse_value(text)


def parse_assignments(items, *, where="--set", error=SettingError,
                      example="section.key=value") -> dict:
    """``["section.key=value", ...]`` -> ``{"section.key": value}`` (later items win).

    The ``--set`` parser of every command (`parse_assignment` for each item).
    """
    out = {}
    for item in items:
        name, value = parse_assignment(item, where=where, error=error, example=example)
        out[name] = value
    return out


def read_sections(path, *, error=SettingError) -> dict:
    """The ``{"section.key": value}`` of a TOML file with one table per section.

    Raises
    ------
    SettingError
        (or ``error``) the file is missing, not TOML, or a top-level entry
        is not a table.
    """
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{path}: file does not exist") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise error(f"{path}: not a readable TOML file: {exc}") from None
    out = {}
    for section, table in data.items():
        if not isinstance(table, dict):
            raise error(f"{path}: [{section}]: expected a table of settings")
        out.update({f"{section}.{k}": v for k, v in table.items()})
    return out


def type_name(default) -> str:
    """How an error message names the type of a setting with this default."""
    if isinstance(default, bool):
        return "a boolean (true or false)"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, float):
        return "a float"
    if isinstance(default, str):
        return "a string"
    if isinstance(default, (list, tuple)):
        return "a list of numbers"
    return type(default).__name__


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def coerce(key: str, value, default, *, where="--set", error=SettingError):
    """``value`` as the type of ``default``, or an error naming ``key``.

    Parameters
    ----------
    key : str
        ``section.key`` (for the message).
    value : object
        The value given (TOML types).
    default : bool, int, float, str or list of numbers
        The setting's default; its type is the expected type.  Other
        defaults (None, objects) take the value unchanged.
    where : str
        Where the value comes from (file name, ``--set``).
    error : type
        The exception class to raise.

    Returns
    -------
    object
        ``value`` converted: numbers to float for a float setting, integral
        numbers to int for an integer setting, lists of numbers to lists of
        floats.

    Raises
    ------
    SettingError
        (or ``error``) a value of the wrong type.
    """
    def bad():
        return error(f"{where}: {key} = {value!r}: expected {type_name(default)} "
                     f"like {default!r}")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad()
        return value
    if isinstance(default, int):
        if not _is_number(value) or not float(value).is_integer():
            raise bad()
        return int(value)
    if isinstance(default, float):
        if not _is_number(value):
            raise bad()
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad()
        return value
    if isinstance(default, (list, tuple)):
        if not (isinstance(value, (list, tuple)) and all(_is_number(v) for v in value)):
            raise bad()
        return [float(v) for v in value]
    return value
