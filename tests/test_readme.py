"""The README's env catalogue is checked against the code so it cannot drift."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import pytest

import ambigrasp  # noqa: F401

README = Path(__file__).resolve().parent.parent / "README.md"


def _section(title: str) -> str:
    text = README.read_text()
    start = text.index(f"### `{title}`")
    end = text.find("\n### ", start + 1)
    return text[start : end if end > 0 else None]


def _obs_table(section: str) -> dict[str, tuple[int, ...]]:
    rows = re.findall(r"^\| `(\w+)` \| \(([\d, ]+)\)", section, flags=re.M)
    return {k: tuple(int(x) for x in shape.replace(" ", "").split(",") if x) for k, shape in rows}


@pytest.mark.parametrize(
    ("env_id", "title"),
    [("ambigrasp/Grasp-v0", "ambigrasp/Grasp-v0"), ("ambigrasp/Lift-v0", "ambigrasp/Lift-v0")],
)
def test_observation_table_matches_space(env_id, title):
    env = gym.make(env_id, object="cube")
    try:
        table = _obs_table(_section(title))
        space = {k: tuple(s.shape) for k, s in env.observation_space.spaces.items()}
        assert table == space
        m = re.search(r"\*\*Action\*\* `Box\(-1, 1, \((\d+),\)\)`", _section(title))
        assert m and (int(m.group(1)),) == env.action_space.shape
    finally:
        env.close()


def test_quick_start_has_exactly_two_commands():
    text = README.read_text()
    block = text.split("## Quick start", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    lines = [x for x in block.strip().splitlines() if x.strip()]
    assert len(lines) == 2
    assert "ambigrasp demo" in lines[0] and "pytest" in lines[1]
    ci = (README.parent / ".ci" / "run").read_text().splitlines()
    assert lines[1].strip() in [x.strip() for x in ci]  # CI runs the README's line verbatim
