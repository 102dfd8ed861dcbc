"""Names that leave the toolkit: as parts of file names, and on a terminal; made safe here only.

Dataset names (of dataset cards, folders and files), predictor names (of
plug-ins and ``--predictions NAME=FILE``), swept parameters and protocols
become parts of file names (figures, job records, logs) and are printed
(tables, the progress display, log lines). Three rules, one function each:

:func:`file_part`
    The one way a name becomes part of a file name: ASCII letters, digits
    and ``- _ . +`` are kept, every other character (a path separator, a
    space, a control character, any non-ASCII letter) becomes ``_``, and a
    run of dots (``..``) or a leading dot becomes ``_``; a name that had to
    change (or is longer than :data:`MAX_PART` characters) gets ``-`` and 8
    hex digits of its SHA-256, so that two names never share a file.
    :func:`named_file` joins such parts under a directory and checks that
    the path it gives lies under that directory.
:func:`terminal_text`
    What a terminal is shown of a text: control characters (C0, DEL, C1),
    line and paragraph separators and the bidirectional overrides are
    written as escapes (``\\x1b``, ``\\u202e``), so that no name can move the
    cursor, set the window title, or reorder what is shown.
:func:`check_name`
    Where the toolkit defines a name (a dataset card's ``name``, a
    ``--predictions`` NAME, a predictor's registration), a name holding such
    a character is refused in one line.
"""

from __future__ import annotations

import logging
import re
import string
import unicodedata
from pathlib import Path

from toolkit.errors import ConfigError, ToolkitError

__all__ = ["file_part", "named_file", "check_within", "terminal_text", "terminal_lines", "check_name",
           "unsafe_characters",
           "TerminalSafeFormatter", "MAX_PART"]

#: Characters a file-name part keeps as they are.
_KEPT = frozenset(string.ascii_letters + string.digits + "-_.+")
_DOTS = re.compile(r"\.{2,}")
#: Longest file-name part kept whole (file names may hold 255 bytes; a part is one of several).
MAX_PART = 80
#: Bidirectional embeddings, overrides and isolates (they reorder what a terminal shows).
_BIDI = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u200e\u200f\u061c")


def _unsafe(c: str) -> bool:
    return unicodedata.category(c) in ("Cc", "Zl", "Zp") or c in _BIDI


def unsafe_characters(text: str) -> list[str]:
    """The characters of ``text`` that :func:`terminal_text` escapes (control characters and the like), in order."""
    return [c for c in str(text) if _unsafe(c)]


def _escape(c: str) -> str:
    code = ord(c)
    return f"\\x{code:02x}" if code <= 0xFF else f"\\u{code:04x}"


def terminal_text(text: object) -> str:
    """``text`` as a terminal may show it: control characters, separators and bidi overrides as escapes.

    ``"\\x1b]0;evil"`` becomes the visible ``\\x1b]0;evil`` (a backslash and
    the hex code); every other character is kept.
    """
    s = str(text)
    return "".join(_escape(c) if _unsafe(c) else c for c in s) if any(_unsafe(c) for c in s) else s


def terminal_lines(text: object) -> str:
    """:func:`terminal_text` of each line of ``text``: its line feeds kept, every other control character escaped."""
    return "\n".join(terminal_text(line) for line in str(text).split("\n"))


def check_name(what: str, name: str, *, error: type[ToolkitError] = ConfigError) -> str:
    """``name`` unchanged, unless it holds a control character (then ``error``, one line naming it).

    Parameters
    ----------
    what : str
        What the name is, for the message (``"--predictions name"``).
    name : str
    error : type
        The :class:`~toolkit.errors.ToolkitError` raised (``RegistryError`` at registration).
    """
    bad = unsafe_characters(name)
    if bad:
        shown = ", ".join(dict.fromkeys(_escape(c) for c in bad))
        raise error(f"{what} {terminal_text(repr(name))} holds control characters ({shown}); choose another name")
    return name


def file_part(name: object, *, unique: bool = True) -> str:
    """A name as one part of a file name (see the module docstring); never empty, never ``.`` or ``..``.

    Parameters
    ----------
    name : object
        The name (its ``str``).
    unique : bool
        Add ``-`` and 8 hex digits of the name's SHA-256 when the name had to
        change, so that two names never share a file. ``False`` where the
        file name carries its own digest already (job keys).

    Examples
    --------
    >>> file_part("zara1")
    'zara1'
    >>> file_part("x/../../ESCAPED")[:16]
    'x_______ESCAPED-'
    """
    text = str(name)
    safe = "".join(c if c in _KEPT else "_" for c in text)
    safe = _DOTS.sub(lambda m: "_" * len(m.group()), safe)  # no "..": a run of dots is no part of a safe name
    if safe.startswith("."):  # nor a hidden file
        safe = "_" + safe[1:]
    if not unique:
        return safe[:MAX_PART] or "_"
    if safe != text or not safe or len(safe) > MAX_PART:
        import hashlib  # here: the command line imports this module, and most of its commands hash nothing

        safe = f"{safe[:MAX_PART]}-{hashlib.sha256(text.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"
    return safe


def check_within(root: str | Path, path: str | Path) -> Path:
    """``path`` unchanged, when it lies under the directory ``root`` (symbolic links followed); else ``ConfigError``."""
    root, path = Path(root), Path(path)
    base = root.resolve()
    target = path.resolve()
    if target != base and base not in target.parents:
        raise ConfigError(f"refusing to write {path}: it lies outside the output directory {root}")
    return path


def named_file(root: str | Path, *parts: object, suffix: str = "") -> Path:
    """``root / "<part>_<part>...<suffix>"``, every part through :func:`file_part`, checked to lie under ``root``.

    Parameters
    ----------
    root : str or Path
        The output directory.
    *parts : object
        Names joined by ``_`` (e.g. ``"window", dataset, predictor, "uncertain"``).
    suffix : str
        The file's suffix with its dot (``".png"``), or ``""``.
    """
    root = Path(root)
    return check_within(root, root / ("_".join(file_part(p) for p in parts) + suffix))


class TerminalSafeFormatter(logging.Formatter):
    """A log formatter whose lines show control characters as escapes (:func:`terminal_text`); one line each."""

    def format(self, record: logging.LogRecord) -> str:
        return terminal_lines(super().format(record))
