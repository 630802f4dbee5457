"""Random city maps: a street grid with blocks of the four obstacle types (spec section 1).

:func:`random_city` lays out open streets (a ring road and a grid of cross
streets at random spacing) and fills each block between them with one kind of
structure: a solid building (Type I), a walled indoor area with a door (Type I
shell, Type IV inside), a building cut by a narrow alley (Type III), a grove of
trees (Type II) or an open plaza.  Every map it returns

- uses all four obstacle types,
- lets the evacuee travel between every pair of open perimeter cells, and
  reach every cell it may occupy from them (8-connected, no corner cutting,
  the movement rule of the core),
- and, by default, yields a valid derived scenario (:func:`derive_scenario`).

Used by the tests (invariants on random maps) and by researchers who want
many maps: ``random_city(32, 40, seed=7).to_text()`` writes one in the map
file format.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fireevac.settings import MAX_WEIGHT, ConfigError, Range, check_numbers, declare_ranges
from fireevac.world.maps import MAX_SIZE, MIN_SIZE, CityMap, MapError
from fireevac.world.terrain import EVACUEE, OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV, TerrainTable

BLOCK_KINDS = ("building", "indoor", "alley", "trees", "plaza")
"""The structures a block can hold, in the order of :attr:`CityGenConfig.kind_weights`."""


@dataclass(frozen=True)
class CityGenConfig:
    """Numbers of the random city generator (spec section 1: a city block of
    buildings, tree rows, alleys and indoor areas among open streets)."""

    density: float = 0.85
    """Share of blocks that hold a structure; the rest are open plazas."""
    block_min: int = 3
    """Smallest side of a block between two streets, cells."""
    block_max: int = 6
    """Largest side of a block between two streets, cells (a map side too short to split is one block)."""
    street_width: int = 1
    """Width of the cross streets, cells."""
    ring_road: bool = True
    """Surround the map with an open street along the whole perimeter."""
    kind_weights: tuple[float, float, float, float] = (0.3, 0.25, 0.2, 0.25)
    """Relative frequency of building, indoor, alley and trees among the blocks that hold a structure."""
    tree_density: float = 0.5
    """Share of the cells of a grove (and a tenth of it in a plaza) that hold a tree."""
    max_attempts: int = 50
    """Layouts tried before giving up (each retry draws a fresh layout from the same seed)."""
    require_scenario: bool = True
    """Only return maps whose derived scenario validates (so ``Sim(map=...)`` runs as is)."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class
        if self.block_max < self.block_min:
            raise ConfigError(f"need 1 <= block_min <= block_max, got {self.block_min}, {self.block_max}")
        if not isinstance(self.kind_weights, tuple) or len(self.kind_weights) != 4 or sum(self.kind_weights) <= 0:
            raise ConfigError(f"kind_weights needs 4 non-negative weights, not all zero, got {self.kind_weights}")


declare_ranges(
    CityGenConfig,
    {
        "density": Range(0, 1),
        "block_min": Range(1, MAX_SIZE, integer=True),
        "block_max": Range(1, MAX_SIZE, integer=True),
        "street_width": Range(1, MAX_SIZE, integer=True),
        "kind_weights": Range(0, MAX_WEIGHT),
        "tree_density": Range(0, 1),
        "max_attempts": Range(1, 10**6, integer=True),
    },
)


def random_city(
    height: int,
    width: int,
    seed: int = 0,
    density: float | None = None,
    config: CityGenConfig | None = None,
) -> CityMap:
    """A random valid city map of ``height`` x ``width`` cells (spec section 1).

    ``density`` (share of blocks holding a structure) overrides the config's.
    The same arguments always give the same map.  Raises ``ValueError`` for a
    size outside 5..512 and ``MapError`` if no valid layout is found (only
    with extreme configurations)."""
    cfg = config or CityGenConfig()
    if density is not None:
        cfg = CityGenConfig(**{**cfg.__dict__, "density": density})
    for name, v in (("height", height), ("width", width)):
        if not isinstance(v, int | np.integer) or not MIN_SIZE <= v <= MAX_SIZE:
            raise ValueError(f"{name} must be an integer in {MIN_SIZE}..{MAX_SIZE}, got {v!r}")
    rng = np.random.default_rng(seed)
    name = f"random-{height}x{width}-s{seed}"
    for _ in range(cfg.max_attempts):
        terrain = _layout(int(height), int(width), cfg, rng)
        if terrain is not None:
            city = CityMap(terrain=terrain, name=name)
            if not cfg.require_scenario or _scenario_ok(city):
                return city
    raise MapError(f"no valid {height}x{width} city found in {cfg.max_attempts} attempts; loosen the config", name)


# ----------------------------------------------------------------------------
# layout
# ----------------------------------------------------------------------------
def _split(length: int, cfg: CityGenConfig, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Blocks ``[start, end)`` along one axis; the cells between them are streets."""
    lo = 1 if cfg.ring_road else 0
    hi = length - 1 if cfg.ring_road else length
    blocks, pos = [], lo
    while pos < hi:
        rest = hi - pos
        top = min(cfg.block_max, rest - cfg.street_width - cfg.block_min)
        if rest <= cfg.block_max or top < cfg.block_min:
            blocks.append((pos, hi))
            break
        size = int(rng.integers(cfg.block_min, top + 1))
        blocks.append((pos, pos + size))
        pos += size + cfg.street_width
    return blocks


def _fill_block(terrain: np.ndarray, r0: int, r1: int, c0: int, c1: int, kind: str, cfg, rng) -> None:
    """Write one structure into the block rows r0..r1-1, cols c0..c1-1."""
    h, w = r1 - r0, c1 - c0
    block = terrain[r0:r1, c0:c1]
    if kind == "building":
        block[:] = TYPE_I
    elif kind == "indoor":
        block[:] = TYPE_I
        if h >= 3 and w >= 3:
            block[1:-1, 1:-1] = TYPE_IV
            side = int(rng.integers(4))  # a door in the middle of one side
            door = {0: (0, w // 2), 1: (h - 1, w // 2), 2: (h // 2, 0), 3: (h // 2, w - 1)}[side]
            block[door] = TYPE_IV
        else:
            block[:] = TYPE_IV
    elif kind == "alley":
        block[:] = TYPE_I
        if h >= w:
            block[:, int(rng.integers(w))] = TYPE_III
            if h >= 5 and rng.random() < 0.5:
                block[int(rng.integers(1, h - 1)), :] = TYPE_III
        else:
            block[int(rng.integers(h)), :] = TYPE_III
            if w >= 5 and rng.random() < 0.5:
                block[:, int(rng.integers(1, w - 1))] = TYPE_III
    elif kind == "trees":
        block[:] = np.where(rng.random((h, w)) < cfg.tree_density, TYPE_II, OPEN)
        if not (block == TYPE_II).any():
            block[int(rng.integers(h)), int(rng.integers(w))] = TYPE_II
    else:  # plaza
        block[:] = np.where(rng.random((h, w)) < cfg.tree_density / 10, TYPE_II, OPEN)


def _layout(H: int, W: int, cfg: CityGenConfig, rng: np.random.Generator) -> np.ndarray | None:
    """One candidate map, repaired to the guarantees of the module, or None."""
    terrain = np.full((H, W), OPEN, dtype=np.int8)
    blocks = [(r0, r1, c0, c1) for r0, r1 in _split(H, cfg, rng) for c0, c1 in _split(W, cfg, rng)]
    weights = np.asarray(cfg.kind_weights, dtype=np.float64)
    weights = weights / weights.sum()
    for r0, r1, c0, c1 in blocks:
        kind = BLOCK_KINDS[int(rng.choice(4, p=weights))] if rng.random() < cfg.density else "plaza"
        _fill_block(terrain, r0, r1, c0, c1, kind, cfg, rng)
    _seal_unreachable(terrain)
    in_block = np.zeros((H, W), dtype=np.bool_)
    for r0, r1, c0, c1 in blocks:
        in_block[r0:r1, c0:c1] = True
    for code in (TYPE_I, TYPE_II, TYPE_III, TYPE_IV):
        if not (terrain == code).any() and not _place(terrain, code, in_block, rng):
            return None
    return terrain if _valid(terrain) else None


def _evacuee_access(terrain: np.ndarray) -> np.ndarray:
    return TerrainTable().access_array()[EVACUEE][terrain]


def _main_component(terrain: np.ndarray) -> tuple[np.ndarray, int]:
    """Component labels of evacuee cells and the label of the open perimeter's (-1 if none)."""
    from fireevac.world.scenario import components, perimeter_cells

    labels = components(_evacuee_access(terrain))
    ring = [p for p in perimeter_cells(*terrain.shape) if terrain[p] == OPEN]
    if not ring:
        return labels, -1
    return labels, int(np.bincount([labels[p] for p in ring]).argmax())


def _seal_unreachable(terrain: np.ndarray) -> None:
    """Turn evacuee cells the open perimeter cannot reach into Type I."""
    labels, main = _main_component(terrain)
    terrain[(labels >= 0) & (labels != main)] = TYPE_I


def _valid(terrain: np.ndarray) -> bool:
    """All four obstacle types, an open cell, every evacuee cell (open perimeter
    cells included) in one component."""
    if not all((terrain == code).any() for code in (OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV)):
        return False
    labels, main = _main_component(terrain)
    if main < 0:
        return False
    return bool(((labels == main) | (labels < 0)).all())


def _place(terrain: np.ndarray, code: int, in_block: np.ndarray, rng: np.random.Generator, tries: int = 200) -> bool:
    """Put one cell of terrain ``code`` inside a block without breaking validity."""
    counts = np.bincount(terrain.ravel(), minlength=5)
    cand = np.argwhere(in_block & (counts[terrain] > 1))
    if len(cand) == 0:
        return False
    for k in rng.permutation(len(cand))[:tries]:
        r, c = cand[k]
        old = terrain[r, c]
        terrain[r, c] = code
        labels, main = _main_component(terrain)
        if main >= 0 and ((labels == main) | (labels < 0)).all():
            return True
        terrain[r, c] = old
    return False


def _scenario_ok(city: CityMap) -> bool:
    from fireevac.world.scenario import derive_scenario, validate_scenario

    try:
        validate_scenario(derive_scenario(city), city)
    except MapError:
        return False
    return True


# ----------------------------------------------------------------------------
# the held-out evaluation cities
# ----------------------------------------------------------------------------
HELD_OUT_CITIES: tuple[tuple[int, int, int], ...] = (
    (20, 20, 9_000_020),
    (28, 28, 9_000_028),
    (36, 36, 9_000_036),
    (48, 48, 9_000_048),
    (64, 64, 9_000_064),
)
"""``(height, width, seed)`` of the generated cities (:func:`random_city` with the default
:class:`CityGenConfig`) that evaluation keeps for itself: the generalist study
(:mod:`fireevac.eval.generalist_study`) measures on them and training refuses them
(:func:`is_held_out`), so its maps stay disjoint from every training map."""


def held_out_city(height: int, width: int, seed: int) -> CityMap:
    """One of the :data:`HELD_OUT_CITIES`, generated (the same map on every call)."""
    if (height, width, seed) not in HELD_OUT_CITIES:
        raise ValueError(f"({height}, {width}, {seed}) is not one of the held-out cities {HELD_OUT_CITIES}")
    return _held_out(height, width, seed)


_HELD_OUT_CACHE: dict[tuple[int, int, int], CityMap] = {}


def _held_out(height: int, width: int, seed: int) -> CityMap:
    key = (height, width, seed)
    if key not in _HELD_OUT_CACHE:
        _HELD_OUT_CACHE[key] = random_city(height, width, seed=seed)
    return _HELD_OUT_CACHE[key]


def is_held_out(city: CityMap) -> bool:
    """Whether ``city``'s terrain is one of the :data:`HELD_OUT_CITIES` (however it was named or stored:
    a map file written from one counts), i.e. a map that training must not use."""
    H, W = city.shape
    return any(
        (h, w) == (H, W) and np.array_equal(_held_out(h, w, s).terrain, city.terrain) for h, w, s in HELD_OUT_CITIES
    )
