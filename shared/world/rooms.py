"""Room types: size ranges, shell colours, the paper's target lists and the scene splits."""

from __future__ import annotations

from dataclasses import dataclass

from ctxnav.world.classes import ROOM_TYPES, check_room_type, classes_in, get_class


@dataclass(frozen=True)
class RoomType:
    """What a room type's shell looks like and which targets the paper searched for in it."""

    name: str
    width: tuple[float, float]  # metres along x
    depth: tuple[float, float]  # metres along y
    height: tuple[float, float]
    floor_palette: tuple[str, ...]
    wall_palette: tuple[str, ...]
    known_targets: tuple[str, ...]  # paper V-A, trained on
    unseen_targets: tuple[str, ...]  # paper V-A, only evaluated
    # What makes the room recognisable: in every scene, placed right after the door and retried;
    # a fixture that still finds no spot is reported (`SceneLayout.missing_fixtures`).
    fixtures: tuple[str, ...] = ()


# Sizes: AI2-THOR's bathrooms are small and its living rooms broad (paper V-E); these ranges keep
# that order. The paper's targets are copied verbatim from section V-A.
ROOMS: dict[str, RoomType] = {
    "kitchen": RoomType(
        "kitchen",
        (4.0, 5.5),
        (4.5, 6.5),
        (2.6, 2.9),
        ("#d9d2c5", "#a89f91", "#7a6a58", "#e8e4dc"),
        ("#f3efe6", "#e3ecef", "#f6e7c8"),
        ("Toaster", "Microwave", "Fridge", "CoffeeMachine", "GarbageCan", "Bowl"),
        ("Mug", "Pot", "Cup"),
        fixtures=("CounterTop", "Fridge", "Sink", "StoveBurner"),
    ),
    "living_room": RoomType(
        "living_room",
        (5.0, 7.0),
        (5.5, 8.0),
        (2.7, 3.0),
        ("#9c6b3f", "#b38b5d", "#7d5a3c", "#c9b79c"),
        ("#efe9e1", "#dfe8df", "#e9dcc9"),
        ("Pillow", "Laptop", "Television", "GarbageCan", "Bowl"),
        ("Sofa", "Box", "TableTop"),
        fixtures=("TVStand", "Television", "Sofa", "CoffeeTable"),  # a seating group facing the TV
    ),
    "bedroom": RoomType(
        "bedroom",
        (3.5, 5.0),
        (4.0, 5.5),
        (2.6, 2.8),
        ("#a47551", "#c4a484", "#8b6f56", "#b9a48f"),
        ("#e7eef3", "#f1e6f0", "#f4f0e4"),
        ("HousePlant", "Lamp", "Book", "AlarmClock"),
        ("Mirror", "CD", "CellPhone"),
        fixtures=("Bed",),
    ),
    "bathroom": RoomType(
        "bathroom",
        (2.6, 3.6),
        (3.0, 4.0),
        (2.5, 2.7),
        ("#e6e6e6", "#c9d6df", "#b0b8bf", "#f0ece2"),
        ("#ffffff", "#dff0f5", "#eef5ea"),
        ("Sink", "ToiletPaper", "SoapBottle", "LightSwitch"),
        ("Toilet", "Towel"),
        fixtures=("CounterTop", "Sink", "Toilet", "ToiletPaperHanger", "ToiletPaper"),  # the vanity carries the Sink
    ),
}
assert tuple(ROOMS) == ROOM_TYPES


def get_room(name: str) -> RoomType:
    return ROOMS[check_room_type(name)]


def fixture_problems() -> list[str]:
    """Why some room's fixtures could not always be placed first (empty when they can): each must
    occur with probability 1, and what it stands on or is placed near must be placed before it (a
    fixture, or the room shell)."""
    problems = []
    for room in ROOMS.values():
        in_room = {c.name for c in classes_in(room.name)}
        shell = {c.name for c in classes_in(room.name) if c.structural}
        for name in room.fixtures:
            cls = get_class(name)
            if name not in in_room or cls.rooms[room.name].probability < 1:
                problems.append(f"{room.name}: fixture {name} does not always occur there")
                continue
            if cls.carriers and not set(cls.carriers) & set(room.fixtures):
                problems.append(f"{room.name}: nothing that carries fixture {name} is a fixture")
            if unplaced := (set(cls.near) & in_room) - set(room.fixtures) - shell:
                problems.append(f"{room.name}: fixture {name} is placed near non-fixtures {sorted(unplaced)}")
    return problems


MAX_TRAIN_SCENES = 1_000_000  # per room type; a sanity bound, far beyond what any run renders


@dataclass(frozen=True)
class Splits:
    """Scene indices per room type. The index space is unbounded; these are the benchmark's.

    Following the paper: indices 0-19 are the first twenty train scenes, of which the first
    `train_scenes` are used (10 in the paper), 20-24 are validation and 25-29 the 5 unseen test
    scenes. Train pools beyond twenty continue at `more_train_from` (30, 31, ...), past the test
    range, so no train pool ever holds a validation or test scene.
    """

    train_scenes: int = 10  # train scenes used per room type (the first of the train pool)
    train_pool: tuple[int, int] = (0, 20)  # the first twenty train indices [start, stop)
    validation: tuple[int, int] = (20, 25)
    test: tuple[int, int] = (25, 30)
    more_train_from: int = 30  # train index 21 onwards: this index and up

    def __post_init__(self) -> None:
        if not 1 <= self.train_scenes <= MAX_TRAIN_SCENES:
            raise ValueError(f"splits.train_scenes must be in 1..{MAX_TRAIN_SCENES}, got {self.train_scenes}")
        held_out = (("validation", self.validation), ("test", self.test))
        for name, (lo, hi) in held_out:
            if not 0 <= lo < hi:
                raise ValueError(f"splits.{name} must be a range [start, stop) with 0 <= start < stop, got {lo, hi}")
        for name, (lo, hi) in held_out:
            if _overlaps(self.train_pool, (lo, hi)):
                raise ValueError(f"splits.train_pool {self.train_pool} overlaps the {name} scenes [{lo}, {hi})")
            if self.more_train_from < hi:
                raise ValueError(
                    f"splits.more_train_from must be >= {hi}, past the {name} scenes; got {self.more_train_from}"
                )

    def indices(self, split: str) -> range | list[int]:
        if split == "train":
            return self.train_indices(self.train_scenes)
        if split in ("validation", "val"):
            return range(*self.validation)
        if split == "test":
            return range(*self.test)
        raise ValueError(f"unknown split {split!r}; allowed: train, validation, test")

    def train_indices(self, count: int) -> list[int]:
        """The first `count` train indices: the train pool, then `more_train_from` onwards."""
        first = list(range(*self.train_pool))[:count]
        return first + list(range(self.more_train_from, self.more_train_from + count - len(first)))

    def check_train(self, indices: tuple[int, ...], field: str) -> None:
        """An error naming `field` if any of `indices` is a validation or test scene."""
        for name, (lo, hi) in (("validation", self.validation), ("test", self.test)):
            clash = sorted(i for i in indices if lo <= i < hi)
            if clash:
                raise ValueError(f"{field} {clash} are {name} scenes [{lo}, {hi}); train on indices outside them")


def _overlaps(a: tuple[int, int], b: tuple[int, int]) -> bool:
    return a[0] < b[1] and b[0] < a[1]


def targets_for(room: str, which: str = "known") -> tuple[str, ...]:
    """The paper's `known` or `unseen` target classes for a room type."""
    r = get_room(room)
    if which == "known":
        return r.known_targets
    if which == "unseen":
        return r.unseen_targets
    raise ValueError(f"unknown target set {which!r}; allowed: known, unseen")
