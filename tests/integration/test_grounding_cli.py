"""`vlfly ground` and the grounding gate in front of a flight, on the real shipped models."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]


def vlfly(*args: str, timeout_s: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vlfly_tools.cli", *args],
        cwd=REPO, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL,
    )  # fmt: skip


def profile_with(tmp_path: Path, **grounding) -> Path:
    data = yaml.safe_load((REPO / "mission_profiles" / "px4_sitl.yaml").read_text())
    data["grounding"] = {"cache_dir": str(tmp_path / "cache"), **grounding}
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_ground_prints_and_writes_the_ranking(tmp_path):
    out = tmp_path / "g.json"
    done = vlfly("ground", "fly to the animal that purrs on the sofa", "--json", str(out),
                 "--profile", str(profile_with(tmp_path)))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "item        : cat" in done.stdout
    result = json.loads(out.read_text())
    for key in ("item", "prompt", "ranking", "ambiguous", "latency_ms"):
        assert key in result
    assert result["item"] == "cat" and result["prompt"] == "a photo of cat"
    assert Path(result["ranking"][0]["image"]).name == "cat.jpg"
    assert sum(r["p"] for r in result["ranking"]) <= 1.0 + 1e-6
    assert result["latency_ms"]["total"] > 0 and result["ambiguous"] is False


def test_ambiguous_grounding_refuses_before_anything_flies(tmp_path):
    profile = profile_with(tmp_path, min_top1_p=0.9999, on_ambiguous="refuse")
    done = vlfly("ground", "fly to the coffee cup", "--profile", str(profile))
    assert done.returncode == 3 and "ambiguous   : True" in done.stdout
    out = tmp_path / "out"
    done = vlfly("demo", "--profile", str(profile), "--out", str(out),
                 "--instruction", "fly to the coffee cup")  # fmt: skip
    assert done.returncode == 3
    assert "ambiguous goal" in done.stderr and "refusing to fly" in done.stderr
    assert not (out / "sim.log").exists()  # the simulator was never started


@pytest.mark.loose_timing  # refused before anything flies: no real-time deadline
@pytest.mark.sitl
def test_demo_refuses_an_instruction_for_another_goal(tmp_path):
    # The box scenario, seed 3, shows the coffee cup; the operator asks for the cat.
    profile = profile_with(tmp_path)
    data = yaml.safe_load(profile.read_text())
    from tests.support.emulator import free_udp_port

    data["vehicle"]["connection"] = f"udpin:127.0.0.1:{free_udp_port()}"
    data["camera"]["port"] = free_udp_port()
    profile.write_text(yaml.safe_dump(data))
    done = vlfly("demo", "--profile", str(profile), "--out", str(tmp_path / "out"),
                 "--instruction", "go to the pet that chases mice",
                 "--gcs-port", str(free_udp_port()))  # fmt: skip
    assert done.returncode == 1
    assert "grounds to 'cat'" in done.stderr and "'coffee cup'" in done.stderr


def test_a_global_verbosity_flag_before_a_tool_command_is_not_a_crash():
    """`vlfly -v sim ...`: the tools with their own parser (sim, eval, train, route) get their
    own arguments, and the global -v / -vv / --verbose before them still sets the log level."""
    from companion.cli import Command, _leading_verbosity, main

    assert _leading_verbosity(["-v", "sim", "-v"]) == (1, 1)
    assert _leading_verbosity(["-vv", "--verbose", "eval"]) == (3, 2)
    assert _leading_verbosity(["fly", "-v"]) == (0, 0)
    assert _leading_verbosity(["-v"]) == (1, 1)
    seen: list[list[str]] = []
    tool = Command("tool", "a tool with its own parser", lambda rest: seen.append(rest) or 0, None)
    assert main(["-v", "tool", "--flag", "-v"], [tool]) == 0
    assert seen == [["--flag", "-v"]]
