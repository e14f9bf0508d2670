"""map_server map files: the YAML header (parsed without PyYAML) and load_map."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estimator.maps.grid import FREE, OCCUPIED, UNKNOWN, MapError, OccupancyGrid
from estimator.maps.images import MAX_MAP_CELLS, decode_image

__all__ = ["BUILTIN_MAPS", "MapMetadata", "builtin_map_path", "load_map", "parse_map_yaml"]

_DATA = Path(__file__).resolve().parents[2] / "data" / "maps"
BUILTIN_MAPS: dict[str, Path] = {
    "turtlebot3_world": _DATA / "turtlebot3_world" / "map.yaml",
    "tb3_maze_2017": _DATA / "tb3_maze_2017" / "map.yaml",
    "office_rplidar": _DATA / "office_rplidar" / "map_office_raw.yaml",
}


@dataclass(frozen=True, slots=True)
class MapMetadata:
    """The fields of a map_server YAML file (docs/protocols/zenoh-ros2.md §5)."""

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"


_LIST_RE = re.compile(r"^\[(.*)\]$")


def _strip_comment(line: str) -> str:
    """Drop a ``#`` comment that is not inside quotes."""
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _scalar(text: str) -> str:
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def _parse_simple_yaml(text: str) -> dict[str, Any]:
    """The subset of YAML map files use: ``key: value`` lines, flow ``[a, b]`` and block ``- a`` lists."""
    out: dict[str, Any] = {}
    current_list: list[str] | None = None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw).rstrip()
        if not line.strip() or line.strip() in ("---", "..."):
            continue
        stripped = line.strip()
        if stripped.startswith("- ") or stripped == "-":
            if current_list is None:
                raise MapError(f"line {lineno}: list item without a key: {raw!r}")
            current_list.append(_scalar(stripped[1:]))
            continue
        key, sep, value = stripped.partition(":")
        if not sep or not key.strip():
            raise MapError(f"line {lineno}: expected 'key: value', got {raw!r}")
        key = _scalar(key)
        value = value.strip()
        m = _LIST_RE.match(value)
        if m:
            out[key] = [_scalar(v) for v in m.group(1).split(",") if v.strip()]
            current_list = None
        elif value == "":
            current_list = []
            out[key] = current_list
        else:
            out[key] = _scalar(value)
            current_list = None
    return out


def _number(fields: dict[str, Any], key: str, default: float | None = None) -> float:
    if key not in fields:
        if default is None:
            raise MapError(f"map YAML has no '{key}' field")
        return default
    try:
        value = float(fields[key])
    except (TypeError, ValueError):
        raise MapError(f"map YAML field '{key}' is not a number: {fields[key]!r}") from None
    if not math.isfinite(value):
        raise MapError(f"map YAML field '{key}' is not finite: {fields[key]!r}")
    return value


def parse_map_yaml(text: str, base_dir: Path) -> MapMetadata:
    """Parse and validate a map_server YAML document; ``image`` is resolved against base_dir.

    Required: image, resolution, origin (3 numbers). Optional (nav2 defaults): negate 0,
    occupied_thresh 0.65, free_thresh 0.196 (TB3's values), mode trinary.
    """
    fields = _parse_simple_yaml(text)
    image = fields.get("image")
    if not isinstance(image, str) or not image:
        raise MapError("map YAML has no 'image' field")
    resolution = _number(fields, "resolution")
    if resolution <= 0:
        raise MapError(f"map YAML 'resolution' must be positive, got {resolution}")
    origin_raw = fields.get("origin")
    if not isinstance(origin_raw, list) or len(origin_raw) != 3:
        raise MapError(f"map YAML 'origin' must be a list [x, y, yaw], got {origin_raw!r}")
    origin = tuple(_number({"origin": v}, "origin") for v in origin_raw)
    negate_raw = str(fields.get("negate", "0")).strip().lower()
    if negate_raw not in ("0", "1", "true", "false"):
        raise MapError(f"map YAML 'negate' must be 0 or 1, got {fields['negate']!r}")
    occupied = _number(fields, "occupied_thresh", 0.65)
    free = _number(fields, "free_thresh", 0.196)
    if not (0.0 <= free <= occupied <= 1.0):
        raise MapError(
            f"map YAML thresholds must satisfy 0 ≤ free ({free}) ≤ occupied ({occupied}) ≤ 1"
        )
    mode = str(fields.get("mode", "trinary")).strip().lower()
    if mode not in ("trinary", "scale", "raw"):
        raise MapError(f"map YAML 'mode' must be trinary, scale or raw, got {fields['mode']!r}")
    path = Path(image)
    if not path.is_absolute():
        path = base_dir / path
    return MapMetadata(
        image=path,
        resolution=resolution,
        origin=(origin[0], origin[1], origin[2]),
        negate=negate_raw in ("1", "true"),
        occupied_thresh=occupied,
        free_thresh=free,
        mode=mode,
    )


def _occupancy_from_shade(
    shade: np.ndarray, alpha: np.ndarray | None, meta: MapMetadata
) -> np.ndarray:
    """Shade → cell value, as map_server's loadMapFromFile (docs/protocols/zenoh-ros2.md §5)."""
    if alpha is not None and meta.mode == "trinary":
        # Trinary averages alpha in with the colour channels (map_server behaviour, UNCONFIRMED for nav2).
        shade = (shade * 3.0 + alpha) / 4.0
    if meta.mode == "raw":
        # raw: the byte value itself, kept if it is a valid occupancy 0..100 (negate not applied, as nav2).
        value = np.rint(shade * 255.0)
        return np.where((value >= 0) & (value <= 100), value, UNKNOWN).astype(np.int8)
    occ = shade if meta.negate else 1.0 - shade
    out = np.full(shade.shape, UNKNOWN, dtype=np.int8)
    occupied = occ > meta.occupied_thresh
    free = occ < meta.free_thresh
    if meta.mode == "scale":
        span = meta.occupied_thresh - meta.free_thresh
        scaled = (
            np.rint((occ - meta.free_thresh) / span * 100.0) if span > 0 else np.zeros_like(occ)
        )
        middle = ~(occupied | free)
        out[middle] = np.clip(scaled[middle], 0, 100).astype(np.int8)
    out[occupied] = OCCUPIED
    out[free] = FREE
    if meta.mode == "scale" and alpha is not None:
        out[alpha < 1.0] = UNKNOWN  # scale: any non-opaque pixel is unknown
    return out


def builtin_map_path(name: str = "turtlebot3_world") -> Path:
    """Path of a map shipped in data/maps: turtlebot3_world (default), tb3_maze_2017, office_rplidar."""
    try:
        return BUILTIN_MAPS[name]
    except KeyError:
        raise MapError(f"no built-in map {name!r}; built in: {', '.join(BUILTIN_MAPS)}") from None


def load_map(yaml_path: str | Path) -> OccupancyGrid:
    """Load a map_server map (YAML + PGM/PNG) into an OccupancyGrid; a built-in map's name also works.

    Raises MapError for a missing file, bad YAML fields, an unreadable or too large image.
    """
    path = Path(yaml_path)
    if not path.exists() and str(yaml_path) in BUILTIN_MAPS:
        path = BUILTIN_MAPS[str(yaml_path)]
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(f"map YAML not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"cannot read map YAML {path}: {exc}") from exc
    meta = parse_map_yaml(text, path.parent)
    try:
        # A PGM's size is known from its header; refuse a file far larger than any allowed map.
        if meta.image.stat().st_size > 4 * MAX_MAP_CELLS:
            raise MapError(f"map image {meta.image} is too large")
        blob = meta.image.read_bytes()
    except FileNotFoundError:
        raise MapError(f"map image not found: {meta.image} (named by {path})") from None
    except (OSError, ValueError) as exc:  # ValueError: e.g. a NUL byte in the image name
        raise MapError(f"cannot read map image {meta.image}: {exc}") from exc
    try:
        shade, alpha = decode_image(blob)
    except MapError as exc:
        raise MapError(f"{meta.image}: {exc}") from exc
    cells = _occupancy_from_shade(shade, alpha, meta)
    # Image row 0 is the top of the map (max y); grid row 0 is the bottom.
    return OccupancyGrid(np.flipud(cells), meta.resolution, meta.origin, source=str(path))
