"""The ``[quality]`` and ``[recovery]`` TOML sections reach the one filter cycle in every command
(docs/estimator.md, "Knowing when it is lost"; docs/bridge.md, "Configuration file")."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from bridge_helpers import free_port

from bridge.config import ConfigError, load_config
from bridge.offline.replay import build_localizer
from estimator.maps import load_map

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "data" / "maps" / "turtlebot3_world" / "map.yaml"


@pytest.mark.timeout(30)
def test_sections_are_read_and_validated(tmp_path: Path) -> None:
    toml = tmp_path / "q.toml"
    toml.write_text("[quality]\nwindow = 3\nlost_fit = 0.4\n[recovery]\nenabled = false\n")
    cfg = load_config("run", {}, toml)
    assert cfg.quality == {"window": 3, "lost_fit": 0.4} and cfg.recovery == {"enabled": False}
    for text, section in [
        ("[quality]\nwindows = 3\n", "quality"),  # unknown key
        ("[quality]\nlost_fit = 0.9\nfound_fit = 0.5\n", "quality"),  # out of order
        ("[recovery]\ninject = 0\n", "recovery"),
    ]:
        toml.write_text(text)
        with pytest.raises(ConfigError, match=rf"\[{section}\]"):
            load_config("run", {}, toml)


@pytest.mark.timeout(60)
def test_replay_localizer_takes_the_sections() -> None:
    loc = build_localizer(
        load_map(MAP),
        max_range=3.5,
        ray_caster="march",
        quality={"window": 3, "found_fit": 0.8},
        recovery={"enabled": False, "candidates": 500},
    )
    assert loc.monitor.config.window == 3 and loc.monitor.config.found_fit == 0.8
    assert not loc.recovery.config.enabled and loc.recovery.config.candidates == 500


@pytest.mark.timeout(120)
def test_sim_honours_the_quality_section(tmp_path: Path) -> None:
    """Thresholds no tracking filter meets (a fit of 0.999 on every scan) make the sim's own
    filter report ``lost``: the section reached the service's Localizer."""
    toml = tmp_path / "strict.toml"
    toml.write_text(
        "[quality]\nwindow = 1\nlost_fit = 0.999\nfound_fit = 1.0\n[recovery]\nenabled = false\n"
    )
    out = subprocess.run(
        [
            sys.executable, "-m", "bridge.cli", "sim", "--config", str(toml), "--view", "off",
            "--duration", "10", "--json", "--zenoh-multicast", "off",
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=100,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    lines = [json.loads(ln) for ln in out.stdout.splitlines() if ln.startswith("{")]
    lost = [ln["quality"]["lost"] for ln in lines if "quality" in ln]
    assert lost and any(lost), lines[-3:]
