"""Parsers of files: map YAML + image (estimator/maps), the TOML config (bridge/config.py), the
CARMEN reader and the rosbag readers (bridge/logs/readers.py). Each input but a bag's is written
to a scratch file (in /dev/shm when there is one) and read through the public entry point; the
bags are read in memory (benchmarks/fuzz/bags.py).

Documented errors: MapError, ConfigError, LogError. Checks on success: a map's cells are
-1..100 in the image's shape; a config is a BridgeConfig; a log has scans in time order and
(K, 3) odometry.
"""

from __future__ import annotations

import gzip
import random
import struct
import zlib
from collections.abc import Callable
from functools import partial
from pathlib import Path

from bridge.config import BridgeConfig, ConfigError, load_config
from bridge.logs.readers import LogError, read_log
from estimator.maps import MapError, load_map
from fuzz.bags import build_bag, check_log
from fuzz.mutate import Field, Sample
from fuzz.runner import Target, Violation

__all__ = ["TARGETS"]

_REPO = Path(__file__).resolve().parents[2]


# -- map YAML + image ------------------------------------------------------------------------
def _pgm(width: int, height: int, maxval: int = 255, ascii: bool = False) -> bytes:
    values = [(x * 37 + y * 11) % (maxval + 1) for y in range(height) for x in range(width)]
    head = f"P{'2' if ascii else '5'}\n# made by fuzz_all\n{width} {height}\n{maxval}\n".encode()
    if ascii:
        return head + " ".join(map(str, values)).encode() + b"\n"
    if maxval > 255:
        return head + struct.pack(f">{len(values)}H", *values)
    return head + bytes(values)


def _png(width: int, height: int, color: int) -> bytes:
    """An 8-bit PNG; row r uses filter type r % 5, so the decoder undoes every filter."""
    channels = {0: 1, 4: 2, 2: 3, 6: 4}[color]
    raw = b"".join(
        bytes((r % 5,)) + bytes((r * 31 + i * 7) % 256 for i in range(width * channels))
        for r in range(height)
    )

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body)
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, color, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def _png_repair(data: bytes, rng: random.Random) -> bytes:
    """Damage the pixel bytes inside a still valid zlib stream (PNG chunk CRCs are not read)."""
    at = data.find(b"IDAT")
    if at < 4:
        return data
    length = int.from_bytes(data[at - 4 : at], "big")
    try:
        raw = bytearray(zlib.decompress(data[at + 4 : at + 4 + length]))
    except zlib.error:
        return data
    for _ in range(rng.randrange(1, 6)):
        if raw:
            raw[rng.randrange(len(raw))] = rng.randrange(256)
    body = zlib.compress(bytes(raw))
    return data[: at - 4] + struct.pack(">I", len(body)) + b"IDAT" + body + data[at + 4 + length :]


def _image_samples() -> list[Sample]:
    pgm_fields = ()
    out = [
        Sample(_pgm(9, 7), text=True, fields=pgm_fields),
        Sample(_pgm(5, 4, maxval=65535), text=True),
        Sample(_pgm(6, 3, maxval=100, ascii=True), text=True),
    ]
    png_fields = (Field(8, 4, "big"), Field(16, 4, "big"), Field(20, 4, "big"), Field(33, 4, "big"))
    for color in (0, 4, 2, 6):
        out.append(Sample(_png(7, 6, color), fields=png_fields, repair=_png_repair))
    return out


_MAP_YAMLS = [
    "image: map.img\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\n"
    "occupied_thresh: 0.65\nfree_thresh: 0.196\n",
    "image: map.img\nresolution: 0.1\norigin: [0, 0, 1.57]\nmode: scale\nnegate: 1\n",
    "image: 'map.img'\nresolution: 0.025  # 2.5 cm\norigin:\n  - 1.0\n  - 2.0\n  - -0.5\nmode: raw\n",
]


class MapHarness:
    """``load_map`` of map.yaml next to map.img; one of the two is the fuzzed input."""

    def __init__(self, workdir: Path, fuzz_image: bool) -> None:
        self.dir = workdir / ("map-image" if fuzz_image else "map-yaml")
        self.dir.mkdir(exist_ok=True)
        self.fuzz_image = fuzz_image
        self.n = 0
        self.images = [s.data for s in _image_samples()]

    def run(self, data: bytes) -> None:
        self.n += 1
        if self.fuzz_image:
            (self.dir / "map.yaml").write_text(_MAP_YAMLS[self.n % len(_MAP_YAMLS)])
            (self.dir / "map.img").write_bytes(data)
        else:
            (self.dir / "map.yaml").write_bytes(data)
            (self.dir / "map.img").write_bytes(self.images[self.n % len(self.images)])
        grid = load_map(self.dir / "map.yaml")
        cells = grid.data
        if cells.ndim != 2 or cells.size == 0 or cells.min() < -1 or cells.max() > 100:
            raise Violation(f"a map of shape {cells.shape} with cells {cells.min()}..{cells.max()}")

    def counted(self) -> dict[str, int]:
        return {}


def _build_map(fuzz_image: bool) -> Callable[[Path], tuple[MapHarness, list[Sample]]]:
    def build(workdir: Path) -> tuple[MapHarness, list[Sample]]:
        if fuzz_image:
            samples = _image_samples()
        else:
            samples = [Sample(y.encode(), text=True) for y in _MAP_YAMLS]
        return MapHarness(workdir, fuzz_image), samples

    return build


# -- TOML configuration ----------------------------------------------------------------------
_TOMLS = [
    """namespace = "tb3"
log_level = "info"
json = false

[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:7447"]
connect = []
multicast_scouting = false

[ros2]
mode = "rmw_zenoh"
domain_id = 7
namespace = "robot1"
distro = "humble"

[devices]
opencr = "/dev/ttyACM0"
opencr_baud = 1000000
lidar = "/dev/ttyUSB0"
lidar_model = "lds02"
model = "waffle_pi"
encoders = "can"
can = "virtual:fuzz"
use_imu = true

[estimator]
initial_pose = "global"
particles = 500
particles_hz = 2.0
status_hz = 1.0

[sim]
duration = 12.5
seed = 3
drive = "zenoh"
start_pose = [0.5, -1.0, 1.57]
wheel_noise = "0.1,0.02,0.02,0.1"
moving_obstacles = 2

[replay]
log = "run.mcap"

[mcl]
particles = 800
kld = true
min_particles = 100
max_particles = 800
alphas = [0.1, 0.1, 0.1, 0.1]

[beam_model]
z_hit = 0.7
z_short = 0.1
z_max = 0.1
z_rand = 0.1
sigma_hit = 0.1
""",
    'namespace = "lab/tb3-2"\n[estimator]\ninitial_pose = "1.0,2.0,0.5"\n[sim]\nworld = "tb3_maze"\n',
    '[devices]\nmotors = "/dev/ttyUSB1"\nmotors_baud = 57600\nlidar_baud = 230400\n',
]


class ConfigHarness:
    def __init__(self, workdir: Path) -> None:
        self.path = workdir / "config.toml"
        self.n = 0

    def run(self, data: bytes) -> None:
        self.n += 1
        self.path.write_bytes(data)
        cfg = load_config(("sim", "run", "replay")[self.n % 3], toml_path=self.path)
        if not isinstance(cfg, BridgeConfig):
            raise Violation(f"load_config returned {type(cfg).__name__}")

    def counted(self) -> dict[str, int]:
        return {}


def _build_config(workdir: Path) -> tuple[ConfigHarness, list[Sample]]:
    return ConfigHarness(workdir), [Sample(t.encode(), text=True) for t in _TOMLS]


# -- logs: CARMEN and rosbags ----------------------------------------------------------------
def _carmen_text() -> bytes:
    lines = ["# CARMEN log written by fuzz_all", "PARAM robot_use_laser on nohost 0"]
    for k in range(4):
        ranges = " ".join(f"{1.0 + 0.1 * ((k + i) % 9):.2f}" for i in range(12))
        t = 0.1 + 0.2 * k
        lines.append(f"ODOM {0.1 * k:.3f} 0.000 {0.01 * k:.3f} 0.1 0.0 0 {t:.6f} fuzz {t:.6f}")
        lines.append(
            f"FLASER 12 {ranges} {0.1 * k:.3f} 0.0 0.0 {0.1 * k:.3f} 0.0 0.0 {t:.6f} fuzz {t:.6f}"
        )
    return ("\n".join(lines) + "\n").encode()


def _carmen_samples() -> list[Sample]:
    text = _carmen_text()
    out = [Sample(text, text=True), Sample(gzip.compress(text, mtime=0), sync=b"\x1f\x8b")]
    real = _REPO / "data" / "logs" / "aces" / "aces-corrected.log.gz"
    if real.exists():
        with gzip.open(real, "rb") as f:
            head = b"".join(f.readline() for _ in range(30))
        out.append(Sample(head, text=True))
    return out


class LogHarness:
    """``read_log`` on one fuzzed CARMEN log file (plain, or gzipped when it starts so)."""

    def __init__(self, workdir: Path, name: str) -> None:
        self.dir = workdir / name
        self.dir.mkdir(exist_ok=True)
        self.name = name

    def run(self, data: bytes) -> None:
        path = self.dir / (f"{self.name}.gz" if data[:2] == b"\x1f\x8b" else self.name)
        for old in self.dir.iterdir():
            old.unlink()
        path.write_bytes(data)
        check_log(read_log(path))

    def counted(self) -> dict[str, int]:
        return {}


def _build_carmen(workdir: Path) -> tuple[LogHarness, list[Sample]]:
    return LogHarness(workdir, "log.log"), _carmen_samples()


TARGETS = (
    Target("map-yaml", "structured", (MapError,), _build_map(False)),
    Target("map-image", "structured", (MapError,), _build_map(True)),
    Target("config-toml", "structured", (ConfigError,), _build_config, max_size=8192),
    Target("carmen", "structured", (LogError,), _build_carmen, max_size=16_384),
    Target("bag-ros1", "structured", (LogError,), partial(build_bag, "bag-ros1"), max_size=65_536),
    Target("bag-mcap", "structured", (LogError,), partial(build_bag, "bag-mcap"), max_size=65_536),
    Target(
        "bag-sqlite3", "structured", (LogError,), partial(build_bag, "bag-sqlite3"), max_size=65_536
    ),
)
