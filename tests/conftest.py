"""Shared fixtures: small renders keep the suite fast; scenes are built once per session."""

from __future__ import annotations

import pytest

from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig

SMALL_RENDER = RenderConfig(width=160, height=120)


@pytest.fixture(scope="session")
def small_world() -> WorldConfig:
    return WorldConfig(render=SMALL_RENDER)


@pytest.fixture(scope="session")
def bathroom(small_world: WorldConfig) -> Scene:
    """A small scene with every state observed once (about 500 states)."""
    scene = Scene("bathroom", 1, small_world)
    scene.ensure_observed()
    return scene


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Under pytest-xdist, the `cluster` tests run one after another on one worker: each starts several
    processes and binds the cluster's fixed ports, and two at once would fight over both."""
    for item in items:
        if item.get_closest_marker("cluster") is not None:
            item.add_marker(pytest.mark.xdist_group("cluster"))
