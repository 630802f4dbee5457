"""Guarded reading of the files the package is given: a size limit, UTF-8 text, JSON whose
nesting, numbers and constants are checked, and YAML without Python tags or alias bombs, each
failure a :class:`ReadError` naming the file.

A user's file is untrusted input: a reader here never lets a malformed file end in a traceback
(a ``RecursionError`` of JSON nested 100,000 deep, a ``ValueError`` of an integer of 5,000 digits)
or in a value the caller does not expect (``NaN``, which JSON does not have but Python's parser
accepts).
"""

from __future__ import annotations

import gzip
import json
import sys
import zlib
from pathlib import Path
from typing import Any

MAX_FILE_BYTES = 1 << 30
"""The largest file a reader accepts by default (1 GiB): past that it is refused unread."""
MAX_YAML_VALUES = 1_000_000
"""The most values a YAML document may hold once its aliases are expanded: a few hundred bytes of
nested aliases (a "billion laughs") would otherwise expand to gigabytes when the document is used."""


class ReadError(ValueError):
    """A file that cannot be read as what it should be; the message names the file."""


def read_text(path: str | Path, what: str, max_bytes: int = MAX_FILE_BYTES, packed: bool = False) -> str:
    """The UTF-8 text of ``path`` (``what`` names it in messages: "replay", "map", ...), gzip-unpacked
    with ``packed``; at most ``max_bytes`` (unpacked) are read."""
    p = Path(path)
    if p.is_dir():
        raise ReadError(f"{p}: is a folder, not a {what} file")
    try:
        with gzip.open(p, "rb") if packed else p.open("rb") as f:
            data = f.read(max_bytes + 1)
    except FileNotFoundError:
        raise ReadError(f"{p}: no such {what} file") from None
    except (gzip.BadGzipFile, EOFError, zlib.error) as exc:
        raise ReadError(f"{p}: not a gzip file, or a truncated one ({exc})") from None
    if len(data) > max_bytes:
        raise ReadError(f"{p}: larger than a {what} file may be ({max_bytes} bytes)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ReadError(f"{p}: not a {what} file (not UTF-8 text: byte {exc.start})") from None


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def parse_json(text: str, source: str, what: str) -> Any:
    """``text`` as JSON, refusing ``NaN``/``Infinity``, integers of more digits than Python converts
    and nesting deeper than the parser recurses; ``source`` names the file in messages."""
    try:
        return json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise ReadError(f"{source}: not a {what} file (invalid JSON at line {exc.lineno}, column {exc.colno}: "
                        f"{exc.msg})") from None  # fmt: skip
    except RecursionError:
        raise ReadError(f"{source}: not a {what} file (JSON nested too deeply)") from None
    except ValueError as exc:  # NaN or Infinity, or an integer past Python's digit limit
        why = str(exc)
        if "digits" in why:
            why = f"an integer of more than {sys.get_int_max_str_digits()} digits"
        raise ReadError(f"{source}: not a {what} file ({why})") from None


def read_json(path: str | Path, what: str, max_bytes: int = MAX_FILE_BYTES) -> Any:
    """The JSON document in ``path``, through :func:`read_text` and :func:`parse_json`."""
    return parse_json(read_text(path, what, max_bytes), str(path), what)


def _expanded_size(value: Any, limit: int) -> int:
    """How many values ``value`` holds counted as a tree (a value reached twice through aliases
    counts twice), stopping once past ``limit``."""
    count, stack = 0, [value]
    while stack and count <= limit:
        item = stack.pop()
        count += 1
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list | tuple | set):
            stack.extend(item)
    return count


def parse_yaml(text: str, source: str, max_values: int = MAX_YAML_VALUES) -> Any:
    """``text`` as YAML with the safe loader (a Python tag such as ``!!python/object`` is refused,
    never run), refusing documents that expand past ``max_values`` values through aliases.
    ``source`` names the text in messages (a file, ``sweep file 's.yaml'``, a ``--set`` value); the
    :class:`ReadError` raised has the bare ``problem`` too."""
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise _yaml_error(f"{source}: not valid YAML{where}: {problem}", problem) from None
    except RecursionError:
        raise _yaml_error(f"{source}: not valid YAML (nested too deeply)", "nested too deeply") from None
    if _expanded_size(data, max_values) > max_values:
        problem = f"its aliases expand to more than {max_values} values"
        raise _yaml_error(f"{source}: {problem}", problem)
    return data


def _yaml_error(message: str, problem: str) -> ReadError:
    err = ReadError(message)
    err.problem = problem
    return err


def read_yaml(path: str | Path, what: str, max_bytes: int = MAX_FILE_BYTES) -> Any:
    """The YAML document in ``path``, through :func:`read_text` and :func:`parse_yaml`."""
    return parse_yaml(read_text(path, what, max_bytes), str(path))
