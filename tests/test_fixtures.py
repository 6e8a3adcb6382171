"""Every scene of a room type has its fixtures, and a living room's seating group faces the TV."""

import logging
import shutil

import numpy as np
import pytest

from ctxnav.world import cache
from ctxnav.world import layout as layout_module
from ctxnav.world import scene as scene_module
from ctxnav.world.boxes import BOX_COLUMNS
from ctxnav.world.classes import ROOM_TYPES
from ctxnav.world.layout import GENERATOR_VERSION, OPEN_FURNITURE_AISLE, Instance, SceneLayout, generate_layout
from ctxnav.world.render import RenderConfig
from ctxnav.world.rooms import ROOMS, fixture_problems
from ctxnav.world.scene import Scene, WorldConfig

SCENES = range(200)
FRONT = {0: (0.0, 1.0), 1: (-1.0, 0.0), 2: (0.0, -1.0), 3: (1.0, 0.0)}  # quarter turns -> facing


def test_fixtures_can_always_be_placed_first():
    assert fixture_problems() == []
    assert all(room.fixtures for room in ROOMS.values())


# 200 layouts per room type, about 35 ms each (generation was 100-150 ms before the candidate
# checks were vectorised): about 7 s per room type on one core, 28 s in all; one test per room
# type, so pytest-xdist spreads them over its workers.
@pytest.mark.parametrize("room", ROOM_TYPES)
def test_every_scene_has_its_fixtures(room):
    for index in SCENES:
        layout = generate_layout(room, index)
        assert layout.missing_fixtures == [], f"{layout.name} lacks {layout.missing_fixtures}"
        assert set(ROOMS[room].fixtures) <= set(layout.classes_present()), layout.name
        if room == "living_room":
            _check_seating_group(layout)


def _one(layout: SceneLayout, cls: str) -> Instance:
    found = [i for i in layout.instances if i.cls == cls]
    assert len(found) == 1, f"{layout.name} has {len(found)} {cls}"
    return found[0]


def _check_seating_group(layout: SceneLayout) -> None:
    """The sofa's front faces the TV (on its stand), the coffee table stands between them, and
    the sofa stands free, an aisle away from every wall: every living room is broad enough (5 m
    or more either way) for that."""
    sofa, tv, table = (_one(layout, c) for c in ("Sofa", "Television", "CoffeeTable"))
    assert layout.instances[tv.carrier].cls == "TVStand", layout.name
    assert sofa.quarter_turns == (tv.quarter_turns + 2) % 4, f"{layout.name}: the sofa does not face the TV"
    forward = np.array(FRONT[sofa.quarter_turns])
    side = np.array([forward[1], -forward[0]])
    centre = np.array([sofa.x, sofa.y])

    def ahead(inst: Instance) -> float:
        return float(forward @ (np.array([inst.x, inst.y]) - centre))

    def across(inst: Instance) -> float:
        return abs(float(side @ (np.array([inst.x, inst.y]) - centre)))

    half_width, half_depth = sofa.size[0] / 2, sofa.size[1] / 2
    assert ahead(tv) > half_depth and across(tv) <= half_width, f"{layout.name}: the TV is not before the sofa"
    assert across(table) <= half_width, f"{layout.name}: the coffee table is beside the sofa"
    front, back = ahead(table) - table.size[1] / 2, ahead(table) + table.size[1] / 2
    assert half_depth < front and back < ahead(tv) - tv.size[1] / 2, f"{layout.name}: table not between"
    x0, y0, x1, y1 = sofa.footprint
    wall = min(x0, y0, layout.width - x1, layout.depth - y1)
    assert wall >= OPEN_FURNITURE_AISLE - 1e-9, f"{layout.name}: the sofa stands {wall:.2f} m from a wall"


def test_a_fixture_with_no_spot_is_redrawn_then_reported(monkeypatch, caplog):
    place = layout_module._Generator.place
    attempts = []

    def no_toilet(self, cls):
        if cls.name == "Toilet":
            attempts.append(self.layout.width)
            return False
        return place(self, cls)

    monkeypatch.setattr(layout_module._Generator, "place", no_toilet)
    with caplog.at_level(logging.WARNING):
        layout = layout_module._with_fixtures("bathroom", 3).place_rest()
    assert layout.missing_fixtures == ["Toilet"] and "Toilet" not in layout.classes_present()
    tries = layout_module.FIXTURE_ATTEMPTS * layout_module.PLACE_TRIES
    assert len(attempts) == tries and len(set(attempts)) > 1  # fresh rooms, not the same one again
    assert f"bathroom_003: no spot for fixtures ['Toilet'] in {layout_module.FIXTURE_ATTEMPTS} attempts" in caplog.text
    assert {"Sink", "ToiletPaper", "Mirror"} <= set(layout.classes_present())  # the rest is still there


def test_the_scene_summary_reports_missing_fixtures(tmp_path):
    from ctxnav.world.describe import scene_summary

    world = WorldConfig(render=RenderConfig(width=64, height=48), cache_dir=str(tmp_path))
    summary = scene_summary(Scene("bathroom", 1, world))
    assert summary["missing_fixtures"] == [] and "Toilet" in summary["classes_present"]


def test_a_cache_of_another_generator_version_is_not_used(tmp_path, monkeypatch):
    """Caches are keyed by the generator version, so scenes of an older generator never mix in."""
    scene = Scene("bathroom", 2, WorldConfig(render=RenderConfig(width=96, height=72), cache_dir=str(tmp_path)))
    monkeypatch.setattr(scene_module, "GENERATOR_VERSION", GENERATOR_VERSION - 1)
    old_file, old_meta = scene.cache_file(), scene.cache_meta()
    cache.save(old_file, old_meta, [np.zeros((0, len(BOX_COLUMNS)), np.int32)] * scene.num_states)
    monkeypatch.undo()
    assert scene.cache_meta()["generator"] == GENERATOR_VERSION != old_meta["generator"]
    assert scene.cache_file() != old_file and not scene.load_cache()
    shutil.copy(old_file, scene.cache_file())  # the current name, an older generator's contents
    assert not scene.load_cache() and not scene.cache_file().exists()
