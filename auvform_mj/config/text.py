"""Reading TOML text safely: scenario files, vehicle model files.

:func:`read_toml` turns every way a file can fail to be a small TOML document
into one :class:`TextError` line: it cannot be read, it is not a regular file,
it is too big, it is not UTF-8, it nests brackets deeper than
:data:`MAX_NESTING`, or it is not TOML. Python's ``tomllib`` parses nested
arrays and inline tables recursively, so a document nested thousands of levels
deep would otherwise end in a ``RecursionError`` traceback; the nesting is
measured first, by a scan that skips strings and comments.

Table headers (``[a.a.a]``) nest without brackets, and a document can also come
from Python (the API's dicts and overrides), so :func:`too_deep` measures the
parsed document itself, without recursing; every reader of a document
(:func:`parse_toml`, and :mod:`auvform_mj.config.scenario` before it copies or
resolves one) asks it first.
"""

from __future__ import annotations

import os
import re
import stat
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Most bytes read from one file. The shipped scenarios are about 3 kB; a
#: resolved one with every default is about 6 kB.
MAX_BYTES = 1 << 20
#: Deepest nesting accepted: of brackets (``[`` and ``{`` outside strings and
#: comments) in the text, and of tables and arrays in the parsed document. The
#: shipped files nest at most 5 deep (``vehicles[0].faults.events[0]``).
MAX_NESTING = 32


class TextError(ValueError):
    """A file is not a readable, small, UTF-8 TOML document; ``str()`` is one line."""


def read_toml(path: Path | str, what: str = "file") -> dict:
    """Parse ``path`` as TOML.

    Args:
        path: the file.
        what: how to call it in messages (``"scenario"``, ``"vehicle model"``).

    Returns:
        The parsed document.

    Raises:
        TextError: one line, starting with ``path``.
    """
    path = Path(path)
    try:
        st = os.stat(path)  # follows symlinks: a link to a directory is a directory
    except OSError as exc:
        raise TextError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise TextError(f"{path}: is a directory, not a {what} file")
    if not stat.S_ISREG(st.st_mode):
        raise TextError(f"{path}: is not a regular file (a device, pipe or socket), not a {what} file")
    if st.st_size > MAX_BYTES:
        raise TextError(f"{path}: {st.st_size} bytes is too big for a {what} file (at most {MAX_BYTES})")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise TextError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    return parse_toml(raw, str(path), what)


def parse_toml(raw: bytes | str, label: str, what: str = "file") -> dict:
    """Parse TOML bytes or text with the checks of :func:`read_toml`; ``label`` starts each message."""
    if isinstance(raw, bytes):
        if len(raw) > MAX_BYTES:
            raise TextError(f"{label}: more than {MAX_BYTES} bytes is too big for a {what} file")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = raw.count(b"\n", 0, exc.start) + 1
            raise TextError(
                f"{label}: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line}); a {what} file is UTF-8 TOML"
            ) from None
    else:
        text = raw
    depth, line = nesting(text)
    if depth > MAX_NESTING:
        raise TextError(f"{label}: brackets nested {depth} deep on line {line}; a {what} nests at most {MAX_NESTING}")
    try:
        doc = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise TextError(f"{label}: not valid TOML: {exc}") from None
    except RecursionError:  # a backstop: the scan above should have caught it
        raise TextError(f"{label}: nested too deeply to parse; a {what} nests at most {MAX_NESTING}") from None
    deep = too_deep(doc)
    if deep is not None:
        raise TextError(f"{label}: {nesting_message(deep, what)}")
    return doc


def too_deep(doc: Any, limit: int = MAX_NESTING) -> list | None:
    """The key path to the first table or array nested deeper than ``limit`` in ``doc``, or ``None``.

    ``doc``: a parsed document, tables as mappings and arrays as lists or tuples
    (a top-level table is at depth 1). A walk with its own stack, not recursion,
    so that any depth (or a cycle, which is infinitely deep) is measured safely;
    a node shared by several parents is walked once per depth.
    """
    if not isinstance(doc, (Mapping, list, tuple)):
        return None
    stack: list[tuple[Any, tuple]] = [(doc, ())]
    seen: set[tuple[int, int]] = set()
    while stack:
        node, path = stack.pop()
        items = node.items() if isinstance(node, Mapping) else enumerate(node)
        for key, value in items:
            if isinstance(value, (Mapping, list, tuple)):
                here = (*path, key)
                if len(here) > limit:
                    return list(here)
                if (id(value), len(here)) not in seen:
                    seen.add((id(value), len(here)))
                    stack.append((value, here))
    return None


def show_path(keys: list) -> str:
    """``["vehicles", 0, "eta0"]`` -> ``"vehicles[0].eta0"``."""
    s = ""
    for k in keys:
        s += f"[{k}]" if isinstance(k, int) else (f".{k}" if s else str(k))
    return s


def nesting_message(path: list, what: str = "scenario") -> str:
    """One line for a :func:`too_deep` path."""
    return f"{show_path(path)}: tables and arrays nest deeper here than the {MAX_NESTING} levels a {what} may"


_SPECIAL = re.compile(r"[\"'#\[\]{}\n]")


def nesting(text: str) -> tuple[int, int]:
    """Deepest nesting of ``[``/``{`` outside strings and comments, and the line where it is reached.

    A scan, not a parser: for text that is not TOML the count is only an
    estimate, which is enough because such text is rejected by the parser anyway.
    """
    i, n, depth, deepest, line, at = 0, len(text), 0, 0, 1, 1
    while True:
        m = _SPECIAL.search(text, i)
        if m is None:
            return deepest, at
        j, ch = m.start(), m.group()
        if ch == "\n":
            line += 1
            i = j + 1
        elif ch == "#":
            k = text.find("\n", j)
            i = n if k < 0 else k  # the newline itself is counted on the next pass
        elif ch in "[{":
            depth += 1
            if depth > deepest:
                deepest, at = depth, line
            i = j + 1
        elif ch in "]}":
            depth = max(0, depth - 1)
            i = j + 1
        else:  # a string: skip to its end, counting the newlines of multi-line ones
            i = _skip_string(text, j)
            line += text.count("\n", j, i)


def _skip_string(text: str, j: int) -> int:
    """Index just past the string that starts at ``j`` (or the end of the text if it never closes)."""
    q = text[j]
    if text.startswith(q * 3, j):
        end = text.find(q * 3, j + 3) if q == "'" else _find_unescaped(text, q * 3, j + 3)
        if end < 0:
            return len(text)
        end += 3
        while end < len(text) and text[end] == q:  # up to two more quotes belong to the content
            end += 1
        return end
    stop = text.find("\n", j + 1)
    stop = len(text) if stop < 0 else stop
    end = text.find(q, j + 1, stop) if q == "'" else _find_unescaped(text, q, j + 1, stop)
    return stop if end < 0 else end + 1


def _find_unescaped(text: str, token: str, start: int, stop: int | None = None) -> int:
    """First ``token`` at or after ``start`` not preceded by an odd run of backslashes."""
    stop = len(text) if stop is None else stop
    k = text.find(token, start, stop)
    while k >= 0:
        b = k - 1
        while b >= start and text[b] == "\\":
            b -= 1
        if (k - 1 - b) % 2 == 0:
            return k
        k = text.find(token, k + 1, stop)
    return -1
