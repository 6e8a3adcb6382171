import re

import pytest

from ctxnav.world.classes import CLASS_NAMES, CLASSES, ROOM_TYPES, get_class, validate_table
from ctxnav.world.rooms import ROOMS, Splits, targets_for


def test_table_is_consistent_and_large_enough():
    assert validate_table() == []
    assert len(CLASSES) >= 100
    assert len(set(CLASS_NAMES)) == len(CLASS_NAMES)
    assert all(re.fullmatch(r"[A-Z][A-Za-z]*", n) for n in CLASS_NAMES), "AI2-THOR style CamelCase names"


def test_every_paper_target_is_a_class_of_its_room():
    for room in ROOM_TYPES:
        for target in (*targets_for(room, "known"), *targets_for(room, "unseen")):
            cls = get_class(target)
            assert room in cls.rooms, f"{target} does not occur in {room}"
            assert cls.rooms[room].probability >= 0.9, f"{target} must appear in most {room} scenes"


@pytest.mark.parametrize(
    "name, carrier, near",
    [
        ("DishSponge", "CounterTop", "Sink"),
        ("SoapBottle", "CounterTop", "Sink"),
        ("Toaster", "CounterTop", None),
        ("CoffeeMachine", "CounterTop", None),
        ("AlarmClock", "SideTable", "Bed"),
        ("Pillow", "Bed", None),
        ("Pillow", "Sofa", None),
        ("RemoteControl", "Sofa", "Television"),
        ("ToiletPaper", "ToiletPaperHanger", None),
    ],
)
def test_real_co_occurrence_is_in_the_table(name, carrier, near):
    cls = get_class(name)
    assert carrier in cls.support
    if near:
        assert near in cls.near
    assert get_class("ToiletPaperHanger").near == ("Toilet",)


def test_unknown_names_are_clear_errors():
    with pytest.raises(ValueError, match="unknown object class 'Spaceship'.*Toaster"):
        get_class("Spaceship")
    with pytest.raises(ValueError, match="unknown room type 'garage'; allowed: kitchen, living_room"):
        targets_for("garage")
    with pytest.raises(ValueError, match="unknown target set"):
        targets_for("kitchen", "imagined")


def test_splits_follow_the_paper():
    s = Splits()
    assert list(s.indices("train")) == list(range(10))
    assert list(s.indices("validation")) == list(range(20, 25))
    assert list(s.indices("test")) == list(range(25, 30))
    assert list(Splits(train_scenes=20).indices("train")) == list(range(20))
    with pytest.raises(ValueError, match="splits.train_scenes"):
        Splits(train_scenes=0)
    with pytest.raises(ValueError, match="unknown split 'dev'"):
        s.indices("dev")
    assert set(ROOMS) == set(ROOM_TYPES)
