"""estimator.maps: map_server maps (real and hand-made), transforms, malformed input."""

from __future__ import annotations

import math
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.maps import (
    BUILTIN_MAPS,
    FeatureMap,
    MapError,
    OccupancyGrid,
    builtin_map_path,
    decode_image,
    load_map,
    parse_map_yaml,
)

# ------------------------------------------------------------------------------ real maps


@pytest.mark.parametrize("name", sorted(BUILTIN_MAPS))
def test_builtin_maps_load_with_their_header(name: str) -> None:
    grid = load_map(builtin_map_path(name))
    assert (grid.width, grid.height) == (384, 384)
    assert grid.resolution == pytest.approx(0.05)
    assert grid.origin == (-10.0, -10.0, 0.0)
    assert grid.data.dtype == np.int8
    assert set(np.unique(grid.data)) <= {-1, 0, 100}
    assert grid.free_mask.sum() > 1000


def test_turtlebot3_world_pixel_statistics_match_the_spec() -> None:
    # docs/estimator-models.md §5.2: values {0: 795, 205: 138 722, 254: 7939};
    # known area x∈[−2.95, 2.70], y∈[−2.60, 2.60]
    grid = load_map(builtin_map_path())
    assert int(grid.occupied_mask.sum()) == 795
    assert int(grid.free_mask.sum()) == 7939
    assert int(grid.unknown_mask.sum()) == 138722
    xy = grid.free_cell_centers()
    assert xy[:, 0].min() > -3.0 and xy[:, 0].max() < 2.75
    assert xy[:, 1].min() > -2.65 and xy[:, 1].max() < 2.65
    assert grid.is_free(-2.0, -0.5)  # the ROS 2 launch files' spawn pose


def test_image_top_row_is_max_y() -> None:
    path = builtin_map_path("office_rplidar")
    blob = (path.parent / "map_office_raw.pgm").read_bytes()
    pixels = np.frombuffer(blob[-384 * 384 :], dtype=np.uint8).reshape(384, 384)
    grid = load_map(path)
    np.testing.assert_array_equal(grid.data == 100, np.flipud(pixels == 0))
    np.testing.assert_array_equal(grid.data == 0, np.flipud(pixels == 254))


def test_load_map_accepts_a_builtin_name_and_rejects_an_unknown_one() -> None:
    assert load_map("tb3_maze_2017").source.endswith("tb3_maze_2017/map.yaml")
    with pytest.raises(MapError, match="turtlebot3_world"):
        builtin_map_path("no_such_map")


# ------------------------------------------------------------------------- hand-made maps

# Two image rows (top row first). Values chosen to sit on each side of TB3's thresholds.
PIXELS = np.array([[0, 205, 254], [100, 128, 255]], dtype=np.uint8)


def _write_pgm(path: Path, pixels: np.ndarray, *, ascii_: bool = False, maxval: int = 255) -> None:
    h, w = pixels.shape
    if ascii_:
        body = "\n".join(" ".join(str(int(v)) for v in row) for row in pixels)
        path.write_bytes(f"P2\n# a comment\n{w} {h}\n{maxval}\n{body}\n".encode())
    elif maxval > 255:
        path.write_bytes(f"P5\n{w} {h}\n{maxval}\n".encode() + pixels.astype(">u2").tobytes())
    else:
        path.write_bytes(f"P5\n# CREATOR: test\n{w} {h}\n{maxval}\n".encode() + pixels.tobytes())


def _write_yaml(path: Path, image: str, extra: str = "") -> Path:
    path.write_text(
        f"image: {image}\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\n"
        f"occupied_thresh: 0.65\nfree_thresh: 0.196\n{extra}"
    )
    return path


# Expected cells, image orientation (top row first), derived by hand from
# docs/protocols/zenoh-ros2.md §5.
EXPECTED = {
    # occ = 1 − v/255: 0→1.0 occ; 205→0.19608 (> 0.196) unknown; 254→0.0039 free;
    # 100→0.608 unknown; 128→0.498 unknown; 255→0 free
    ("trinary", 0): [[100, -1, 0], [-1, -1, 0]],
    # occ = v/255: 0→free; 205→0.804 occ; 254, 255→occ; 100→0.392, 128→0.502 unknown
    ("trinary", 1): [[0, 100, 100], [-1, -1, 100]],
    # scale: between the thresholds rint((occ − 0.196)/(0.65 − 0.196)·100): 205→0, 100→91, 128→67
    ("scale", 0): [[100, 0, 0], [91, 67, 0]],
    # raw: the byte itself when 0..100, else unknown (nav2 does not negate raw maps)
    ("raw", 0): [[0, -1, -1], [100, -1, -1]],
    ("raw", 1): [[0, -1, -1], [100, -1, -1]],
}


@pytest.mark.parametrize(("mode", "negate"), sorted(EXPECTED))
def test_tiny_pgm_in_each_mode(tmp_path: Path, mode: str, negate: int) -> None:
    _write_pgm(tmp_path / "m.pgm", PIXELS)
    yaml = _write_yaml(tmp_path / "m.yaml", "m.pgm", f"negate: {negate}\nmode: {mode}\n")
    grid = load_map(yaml)
    np.testing.assert_array_equal(grid.data, np.flipud(np.array(EXPECTED[(mode, negate)])))
    assert grid.origin == (1.0, 2.0, 0.0) and grid.resolution == 0.1


def test_p2_and_16_bit_p5_decode_like_8_bit_p5(tmp_path: Path) -> None:
    _write_pgm(tmp_path / "a.pgm", PIXELS)
    _write_pgm(tmp_path / "b.pgm", PIXELS, ascii_=True)
    _write_pgm(tmp_path / "c.pgm", PIXELS.astype(np.int64) * 257, maxval=65535)
    grids = [load_map(_write_yaml(tmp_path / f"{n}.yaml", f"{n}.pgm")) for n in "abc"]
    for g in grids[1:]:
        np.testing.assert_array_equal(g.data, grids[0].data)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")


def _paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def _write_png_gray(path: Path, pixels: np.ndarray) -> None:
    """A gray 8-bit PNG whose rows use filters 0..4 in turn (a hand-written encoder)."""
    h, w = pixels.shape
    raw = bytearray()
    prev = [0] * w
    for r in range(h):
        row = [int(v) for v in pixels[r]]
        kind = r % 5
        out = []
        for i, x in enumerate(row):
            a = row[i - 1] if i else 0
            b = prev[i]
            c = prev[i - 1] if i else 0
            pred = [0, a, b, (a + b) >> 1, _paeth(a, b, c)][kind]
            out.append((x - pred) & 0xFF)
        raw += bytes([kind]) + bytes(out)
        prev = row
    ihdr = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(bytes(raw)))
        + _png_chunk(b"IEND", b"")
    )


def test_png_with_every_filter_type_decodes_like_the_pgm(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    pixels = rng.choice(np.array([0, 205, 254], dtype=np.uint8), size=(11, 13))
    _write_png_gray(tmp_path / "m.png", pixels)
    _write_pgm(tmp_path / "m.pgm", pixels)
    a = load_map(_write_yaml(tmp_path / "a.yaml", "m.png"))
    b = load_map(_write_yaml(tmp_path / "b.yaml", "m.pgm"))
    np.testing.assert_array_equal(a.data, b.data)


@pytest.mark.parametrize("mode", ["L", "RGB", "RGBA", "LA"])
def test_png_written_by_pillow_decodes(tmp_path: Path, mode: str) -> None:
    pil = pytest.importorskip("PIL.Image")  # Pillow comes with matplotlib, a test dependency
    rng = np.random.default_rng(4)
    gray = rng.integers(0, 256, size=(17, 23), dtype=np.uint8)
    img = pil.fromarray(gray, mode="L").convert(mode)
    img.save(tmp_path / "m.png", optimize=True)
    shade, alpha = decode_image((tmp_path / "m.png").read_bytes())
    np.testing.assert_allclose(shade, gray / 255.0, atol=1e-12)
    assert (alpha is None) == (mode in ("L", "RGB"))


def test_yaml_with_comments_quotes_and_a_block_list(tmp_path: Path) -> None:
    _write_pgm(tmp_path / "my map.pgm", PIXELS)
    (tmp_path / "m.yaml").write_text(
        "# saved by hand\n"
        "image: 'my map.pgm'   # quoted, with a space\n"
        "resolution: 0.1\n"
        "origin:\n  - -1.5\n  - 2\n  - 0.0\n"
        'mode: "trinary"\n'
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    grid = load_map(tmp_path / "m.yaml")
    assert grid.origin == (-1.5, 2.0, 0.0)


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("resolution: 0.1\norigin: [0, 0, 0]\n", "image"),
        ("image: m.pgm\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\nresolution: abc\norigin: [0, 0, 0]\n", "not a number"),
        ("image: m.pgm\nresolution: -0.1\norigin: [0, 0, 0]\n", "positive"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n", "origin"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, x, 0]\n", "not a number"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nmode: fancy\n", "mode"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 2\n", "negate"),
        (
            "image: m.pgm\nresolution: 0.1\norigin: [0,0,0]\nfree_thresh: 0.9\noccupied_thresh: 0.5\n",
            "thresholds",
        ),
        ("image: m.pgm\nresolution: nan\norigin: [0, 0, 0]\n", "finite"),
        ("just some words\n", "key: value"),
        ("image: missing.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "not found"),
    ],
)
def test_bad_yaml_fields_raise_map_error(tmp_path: Path, yaml_text: str, message: str) -> None:
    _write_pgm(tmp_path / "m.pgm", PIXELS)
    (tmp_path / "m.yaml").write_text(yaml_text)
    with pytest.raises(MapError, match=message):
        load_map(tmp_path / "m.yaml")


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (b"P5\n3 2\n255\n\x00\x01", "truncated"),
        (b"P5\n3", "truncated"),
        (b"P5\nx y\n255\n", "not numeric"),
        (b"P5\n100000 100000\n255\n\x00", "too large"),
        (b"P5\n0 2\n255\n", "no pixels"),
        (b"P5\n3 2\n0\n\x00" * 6, "maxval"),
        (b"P2\n2 1\n255\n1 zz\n", "not numeric"),
        (b"P2\n2 1\n9\n1 10\n", "outside 0..maxval"),
        (b"P2\n2 1\n9\n1 -1\n", "outside 0..maxval"),
        (b"GIF89a....", "neither"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\x0dIHDR", "truncated"),
        (b"\x89PNG\r\n\x1a\n", "no IHDR"),
        (b"", "neither"),
    ],
)
def test_unreadable_images_raise_map_error(tmp_path: Path, image: bytes, message: str) -> None:
    (tmp_path / "m.pgm").write_bytes(image)
    yaml = _write_yaml(tmp_path / "m.yaml", "m.pgm")
    with pytest.raises(MapError, match=message):
        load_map(yaml)


def test_missing_yaml_raises_map_error(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="not found"):
        load_map(tmp_path / "nope.yaml")
    assert issubclass(MapError, ValueError)


# ------------------------------------------------------------------------------ transforms


def test_world_cell_round_trip_and_corner_convention() -> None:
    grid = OccupancyGrid(np.zeros((4, 5), dtype=np.int8), 0.5, (1.0, -2.0, 0.0))
    col, row = grid.world_to_cell([1.0, 1.49, 1.5, 0.99], [-2.0, -1.51, -1.5, -2.0])
    assert list(col) == [0, 0, 1, -1] and list(row) == [0, 0, 1, 0]
    x, y = grid.cell_to_world([0, 4], [0, 3])
    np.testing.assert_allclose(x, [1.25, 3.25])
    np.testing.assert_allclose(y, [-1.75, -0.25])
    c2, r2 = grid.world_to_cell(x, y)
    assert list(c2) == [0, 4] and list(r2) == [0, 3]
    assert grid.size_m == (2.5, 2.0)


def test_origin_yaw_rotates_the_grid_about_its_corner() -> None:
    grid = OccupancyGrid(np.zeros((2, 3), dtype=np.int8), 1.0, (10.0, 0.0, math.pi / 2))
    # with yaw = 90° the grid's columns run along world +y and its rows along world −x
    x, y = grid.cell_to_world(2, 0)
    assert (float(x), float(y)) == pytest.approx((9.5, 2.5))
    col, row = grid.world_to_cell(9.5, 2.5)
    assert (int(col), int(row)) == (2, 0)
    assert not grid.is_free(10.5, 0.5)  # behind the corner: off the map


def test_is_free_and_value_at_off_the_map() -> None:
    data = np.array([[0, 100], [-1, 0]], dtype=np.int8)
    grid = OccupancyGrid(data, 1.0)
    assert list(grid.is_free([0.5, 1.5, 0.5, 1.5, -0.5, 5.0], [0.5, 0.5, 1.5, 1.5, 0.5, 0.5])) == [
        True,
        False,
        False,
        True,
        False,
        False,
    ]
    assert list(grid.value_at([-1.0, 1.5], [0.5, 0.5], off_map=100)) == [100, 100]
    np.testing.assert_allclose(grid.free_cell_centers(), [[0.5, 0.5], [1.5, 1.5]])


def test_grid_is_immutable_validated_and_hashable_by_content() -> None:
    data = np.zeros((3, 3), dtype=np.int8)
    grid = OccupancyGrid(data, 0.05)
    data[0, 0] = 100  # the grid keeps its own copy
    assert grid.data[0, 0] == 0
    with pytest.raises(ValueError):
        grid.data[0, 0] = 1
    assert OccupancyGrid(np.zeros((3, 3)), 0.05).digest == grid.digest
    assert OccupancyGrid(np.zeros((3, 3)), 0.10).digest != grid.digest
    with pytest.raises(MapError):
        OccupancyGrid(np.zeros(3), 0.05)
    with pytest.raises(MapError):
        OccupancyGrid(np.full((2, 2), 101), 0.05)
    with pytest.raises(MapError):
        OccupancyGrid(np.zeros((2, 2)), 0.0)
    with pytest.raises(MapError):
        OccupancyGrid(np.zeros((2, 2)), 0.05, (0.0, math.inf, 0.0))


def test_feature_map() -> None:
    fm = FeatureMap.from_landmarks([(1.0, 2.0, 7), (3.0, -1.0, 8)])
    assert len(fm) == 2
    np.testing.assert_array_equal(fm.positions, [[1.0, 2.0], [3.0, -1.0]])
    np.testing.assert_array_equal(fm.signatures, [7.0, 8.0])
    with pytest.raises(MapError):
        FeatureMap(np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(MapError):
        FeatureMap(np.array([[math.nan, 0.0]]), np.zeros(1))


# ---------------------------------------------------------------------------- bad input fuzz

_PGM_HEAD = st.sampled_from([b"P5", b"P2", b"\x89PNG\r\n\x1a\n", b""])


@settings(max_examples=300, deadline=None)
@given(head=_PGM_HEAD, body=st.binary(max_size=200))
def test_arbitrary_image_bytes_decode_or_raise_map_error(head: bytes, body: bytes) -> None:
    try:
        shade, _ = decode_image(head + body)
    except MapError:
        return
    assert shade.ndim == 2 and np.all((shade >= 0) & (shade <= 1))


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(
                [
                    "image",
                    "resolution",
                    "origin",
                    "negate",
                    "mode",
                    "occupied_thresh",
                    "free_thresh",
                    "x",
                ]
            ),
            st.one_of(
                st.text(max_size=12),
                st.sampled_from(["[1, 2, 3]", "0.05", "[a, b]", "", "'q'", "1e400"]),
            ),
        ),
        max_size=8,
    )
)
def test_arbitrary_yaml_parses_or_raises_map_error(fields: list[tuple[str, str]]) -> None:
    text = "\n".join(f"{k}: {v}" for k, v in fields)
    try:
        meta = parse_map_yaml(text, Path("/nonexistent"))
    except MapError:
        return
    assert meta.resolution > 0 and len(meta.origin) == 3


def _unfilter_reference(raw: bytes, height: int, stride: int, bpp: int) -> list[bytearray]:
    """PNG's per-byte definition (specification section 9), a plain loop."""
    rows, prev = [], bytearray(stride)
    for r in range(height):
        kind, cur = (
            raw[r * (stride + 1)],
            bytearray(raw[r * (stride + 1) + 1 : (r + 1) * (stride + 1)]),
        )
        for i in range(stride):
            a = cur[i - bpp] if i >= bpp else 0
            b, c = prev[i], (prev[i - bpp] if i >= bpp else 0)
            cur[i] = (cur[i] + [0, a, b, (a + b) >> 1, _paeth(a, b, c)][kind]) & 0xFF
        rows.append(cur)
        prev = cur
    return rows


@pytest.mark.parametrize("bpp", [1, 2, 3, 4, 6, 8])
def test_png_unfilter_agrees_with_the_per_byte_definition(bpp: int) -> None:
    from estimator.maps.images import _unfilter_png

    rng = np.random.default_rng(bpp)
    height, stride = 12, 9 * bpp
    raw = bytearray()
    for r in range(height):
        raw.append(r % 5)  # every filter type, in turn
        raw += rng.integers(0, 256, stride, dtype=np.uint8).tobytes()
    got = _unfilter_png(bytes(raw), height, stride, bpp)
    assert [bytes(row) for row in got] == [
        bytes(row) for row in _unfilter_reference(bytes(raw), height, stride, bpp)
    ]
