"""Exception types that the front turns into one clear line (never a traceback)."""

from __future__ import annotations

import reprlib


class UserError(Exception):
    """An input the user controls (file, option, config key, log) is wrong.

    The message names the file, key or line and the rule that was broken.
    """


class ConfigError(UserError):
    """A YAML config file is malformed or violates a rule."""


class DbcError(UserError):
    """The DBC is missing, malformed, or lacks a frame/signal the contract requires."""


class BusConfigError(UserError):
    """A python-can interface or channel cannot be opened as configured."""



#: Longest rendering of a user's value inside an error message (characters).
SHOWN_MAX_CHARS = 60

_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = SHOWN_MAX_CHARS


def shown(value: object, limit: int = SHOWN_MAX_CHARS) -> str:
    """A bounded ``repr(value)`` for an error message: at most about ``limit`` characters.

    Every config error quotes values and keys through this, so a hostile value (a huge or
    deeply nested list, a megabyte string) cannot turn one error line into megabytes.
    Containers show their first items (``reprlib``); a shortened text states the full size.
    """
    try:
        text = _REPR.repr(value)
    except (ValueError, RecursionError):  # an int beyond Python's str digit limit
        text = f"<{type(value).__name__}>"
    note = ""
    if isinstance(value, (list, tuple, dict, set, frozenset)) and "..." in text:
        note = f" ({len(value)} items)"
    elif isinstance(value, str) and len(value) + 2 > len(text):
        note = f" ({len(value)} chars)"
    if len(text) > limit:
        text = text[: max(limit - 3, 1)] + "..."
    return text + note


#: The most characters of a library's exception text an error line quotes.
EXC_TEXT_MAX_CHARS = 300


def exc_text(exc: BaseException, limit: int = EXC_TEXT_MAX_CHARS) -> str:
    """A library exception as one bounded line: whitespace folded, at most ``limit`` characters
    (cantools quotes the offending DBC line whole: a 60 000-character line made a 60 KB error)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if len(text) > limit:
        text = f"{text[:limit]}... ({len(text)} characters)"
    return text


#: The rule a user-given name must keep where it becomes a file or folder name (campaign ``name``, ``runlog.name``).
PLAIN_NAME_RULE = ("a plain file name: no path separator, not starting with '.', printable, at most 100 characters "
                   "and 100 bytes in UTF-8")


def plain_name_ok(name: object) -> bool:
    """True when ``name`` keeps :data:`PLAIN_NAME_RULE` (the one check; "../../x", "/abs", ".." and hidden names wrote
    outside their folder or out of sight)."""
    return (isinstance(name, str) and bool(name) and "/" not in name and "\\" not in name and not name.startswith(".")
            and name.isprintable() and len(name) <= 100 and len(name.encode("utf-8", "replace")) <= 100)
