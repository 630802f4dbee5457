"""City maps: the text format of spec section 1 and its loader."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from fireevac.world.terrain import TERRAIN_CHARS

MIN_SIZE = 5
"""Smallest accepted map side, cells (spec section 1)."""
MAX_SIZE = 512
"""Largest accepted map side, cells (spec section 1)."""


class MapError(ValueError):
    """A map or scenario file is malformed; the message names file, line and column."""

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None, col: int | None = None):
        where = ""
        if path is not None:
            where = str(path)
            if line is not None:
                where += f":{line}"
                if col is not None:
                    where += f":{col}"
            where += ": "
        super().__init__(where + message)
        self.path, self.line, self.col = path, line, col


@dataclass(frozen=True)
class CityMap:
    """A loaded map: ``terrain[row, col]`` holds terrain codes (see ``terrain.py``)."""

    terrain: np.ndarray
    name: str
    path: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.terrain.shape  # type: ignore[return-value]

    def to_text(self) -> str:
        """The map in file format (round-trips through :func:`parse_map`)."""
        chars = {v: k for k, v in TERRAIN_CHARS.items()}
        return "\n".join("".join(chars[int(v)] for v in row) for row in self.terrain) + "\n"


def builtin_maps() -> list[str]:
    """Names of the maps shipped with the package (``"default"``, ...)."""
    root = resources.files("fireevac") / "data" / "maps"
    return sorted(p.name[:-4] for p in root.iterdir() if p.name.endswith(".txt"))


def resolve_map_path(name_or_path: str | Path) -> Path:
    """A shipped map name or a file path, as a path; raises MapError if missing."""
    p = Path(name_or_path)
    if p.suffix == "" and str(name_or_path) in builtin_maps():
        return Path(str(resources.files("fireevac") / "data" / "maps" / f"{name_or_path}.txt"))
    if not p.exists():
        raise MapError(f"no such map file (shipped maps: {', '.join(builtin_maps())})", p)
    return p


def parse_map(text: str, path: str | Path = "<string>", name: str | None = None) -> CityMap:
    """Parse map text; every problem raises :class:`MapError` with line and column.

    Lines end at ``"\n"`` (or ``"\r\n"``) only: no other character (NEL, the Unicode line and
    paragraph separators, form feed), which ``str.splitlines`` would break at, ends a line, so a
    comment holding one stays a comment and a row holding one is refused at its column."""
    rows: list[list[int]] = []
    width = None
    first_line = None
    for lineno, raw in enumerate(text.split("\n"), start=1):
        line = raw.rstrip("\r")
        if line.strip() == "" or line.startswith(";"):
            continue
        line = line.rstrip()
        row = []
        for colno, ch in enumerate(line, start=1):
            code = TERRAIN_CHARS.get(ch)
            if code is None:
                raise MapError(
                    f"unknown map character {ch!r} (allowed: {' '.join(TERRAIN_CHARS)})", path, lineno, colno
                )
            row.append(code)
        if width is None:
            width, first_line = len(row), lineno
        elif len(row) != width:
            raise MapError(
                f"ragged rows: this row has {len(row)} cells, the first (line {first_line}) has {width}",
                path,
                lineno,
                min(len(row), width) + 1,
            )
        rows.append(row)
    if not rows:
        raise MapError("the map has no rows", path)
    h, w = len(rows), width or 0
    if not (MIN_SIZE <= h <= MAX_SIZE and MIN_SIZE <= w <= MAX_SIZE):
        raise MapError(f"map is {h}x{w}; sizes from {MIN_SIZE}x{MIN_SIZE} to {MAX_SIZE}x{MAX_SIZE} are accepted", path)
    terrain = np.array(rows, dtype=np.int8)
    if not (terrain == 0).any():
        raise MapError("the map has no open cell ('.')", path)
    return CityMap(terrain=terrain, name=name or Path(str(path)).stem, path=Path(str(path)) if path else None)


def load_map(path: str | Path = "default") -> CityMap:
    """Load a map file, or a shipped map by name (``"default"``)."""
    p = resolve_map_path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark is not a map cell
    except UnicodeDecodeError as exc:
        raise MapError(f"not UTF-8 text ({exc.reason})", p) from None
    except OSError as exc:
        raise MapError(f"cannot read: {exc.strerror}", p) from None
    return parse_map(text, p, name=p.stem)
