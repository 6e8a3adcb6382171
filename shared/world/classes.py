"""The object class table: every class the procedural rooms can contain, in one place.

Names follow AI2-THOR's object types so results and embeddings line up with the paper. Each row
says what the class looks like (shape, size range, colour palette), where it occurs (room types
with probability and count), what it stands on, and what it is usually near. The scene generator
reads nothing else, so co-occurrence in our rooms is exactly what this table states: a
DishSponge lies on a CounterTop next to the Sink because its row says so.
"""

from __future__ import annotations

from dataclasses import dataclass

from ctxnav.world.shapes import SHAPES, Surface, surfaces

ROOM_TYPES = ("kitchen", "living_room", "bedroom", "bathroom")
FLOOR, WALL = "floor", "wall"


@dataclass(frozen=True)
class Occurrence:
    """How often a class appears in a room type: with `probability`, `low`..`high` instances."""

    probability: float
    low: int = 1
    high: int = 1


@dataclass(frozen=True)
class ObjectClass:
    """One row of the class table. Sizes are (width, depth, height) in metres."""

    name: str
    shape: str
    size_min: tuple[float, float, float]
    size_max: tuple[float, float, float]
    palette: tuple[str, ...]  # "#rrggbb" colours; one is drawn per instance, then jittered
    rooms: dict[str, Occurrence]
    support: tuple[str, ...]  # "floor", "wall", or names of classes whose surfaces carry it
    near: tuple[str, ...] = ()  # classes it is usually placed close to
    placement: str = "wall"  # on the floor: "wall" (back to a wall) or "open" (free-standing)
    on: str = "on"  # on a carrier: "on" (anywhere), "back" (at the back edge), "hang" (in front)
    mount: tuple[float, float] = (0.0, 0.0)  # wall-mounted: height range of the bottom edge
    near_distance: float = 0.0  # preferred distance to the `near` object (0: as close as possible)
    in_front: bool = False  # free-standing: always before the front of its `near` object, facing it
    keep_clear: float = 0.0  # depth in front of it (metres) that floor furniture must leave free
    structural: bool = False  # part of the room shell rather than a thing one would search for

    @property
    def surfaces(self) -> tuple[Surface, ...]:
        return surfaces(self.shape)

    @property
    def on_floor(self) -> bool:
        return FLOOR in self.support

    @property
    def on_wall(self) -> bool:
        return WALL in self.support

    @property
    def carriers(self) -> tuple[str, ...]:
        return tuple(s for s in self.support if s not in (FLOOR, WALL))


@dataclass(frozen=True)
class _Palettes:
    wood: tuple[str, ...] = ("#8b5a2b", "#a0522d", "#c19a6b", "#6f4e37", "#deb887", "#5c4033")
    metal: tuple[str, ...] = ("#b0b3b8", "#8a8d91", "#d9d9d9", "#5f6366")
    dark: tuple[str, ...] = ("#2b2b2b", "#3c3c3c", "#1f2a36", "#4a3b35")
    white: tuple[str, ...] = ("#f2f2f2", "#e6e6e0", "#fafaf5", "#dcdcdc")
    fabric: tuple[str, ...] = ("#7b8fa6", "#a65e5e", "#5e7f5e", "#c2b280", "#6b5b95", "#8c8c8c", "#d9a066")
    plastic: tuple[str, ...] = ("#d94848", "#4876d9", "#48b04f", "#e3c53b", "#f08a24", "#9b59b6", "#2fb5b5")
    stone: tuple[str, ...] = ("#d8d4cc", "#9e9a91", "#5a5752", "#e8e1d3", "#3d3b38")
    glass: tuple[str, ...] = ("#a8d8e8", "#c7e6d7", "#d0d8f0", "#e0f0f8")
    paper: tuple[str, ...] = ("#f5f0e1", "#e8dcc0", "#fffaf0")
    cardboard: tuple[str, ...] = ("#c8a165", "#b58a4c", "#d2b48c")
    green: tuple[str, ...] = ("#2e7d32", "#4caf50", "#3b6e22", "#6b8e23")
    fruit: tuple[str, ...] = ("#c0392b", "#e74c3c", "#27ae60", "#f1c40f")


P = _Palettes()


def _o(probability: float, low: int = 1, high: int = 1) -> Occurrence:
    return Occurrence(probability, low, high)


def _c(
    name: str,
    shape: str,
    size_min: tuple[float, float, float],
    size_max: tuple[float, float, float],
    palette: tuple[str, ...],
    rooms: dict[str, Occurrence],
    support: tuple[str, ...],
    **kw,
) -> ObjectClass:
    return ObjectClass(name, shape, size_min, size_max, palette, rooms, support, **kw)


K, L, B, T = ROOM_TYPES
SURFACES_SMALL_KITCHEN = ("CounterTop", "DiningTable", "ShelvingUnit")
SURFACES_LIVING = ("CoffeeTable", "SideTable", "TVStand", "ShelvingUnit", "TableTop")
SURFACES_BEDROOM = ("SideTable", "Dresser", "Desk", "Shelf")

# fmt: off
CLASSES: tuple[ObjectClass, ...] = (
    # --- the room shell: doors, windows, switches ---------------------------------------------
    _c("Door", "panel", (0.8, 0.05, 2.0), (0.9, 0.06, 2.1), P.wood + P.white,
       {K: _o(1), L: _o(1), B: _o(1), T: _o(1)}, (WALL,), keep_clear=0.9, structural=True),
    _c("Window", "panel", (0.8, 0.06, 1.0), (1.6, 0.08, 1.3), P.glass,
       {K: _o(0.7), L: _o(0.9, 1, 2), B: _o(0.9), T: _o(0.4)}, (WALL,), mount=(0.95, 1.1)),
    _c("LightSwitch", "panel", (0.08, 0.02, 0.12), (0.1, 0.03, 0.14), P.white,
       {K: _o(1), L: _o(1), B: _o(1), T: _o(1)}, (WALL,), near=("Door",), mount=(1.15, 1.3)),
    _c("Blinds", "panel", (0.8, 0.02, 0.5), (1.4, 0.03, 0.8), P.white + P.wood, {K: _o(0.3), L: _o(0.3), B: _o(0.5)},
       ("Window",), on="hang"),
    _c("Curtains", "panel", (0.3, 0.05, 1.5), (0.5, 0.07, 1.9), P.fabric, {L: _o(0.6, 1, 2), B: _o(0.5, 1, 2)},
       (WALL,), near=("Window",), mount=(0.3, 0.5)),
    _c("Painting", "panel", (0.5, 0.03, 0.4), (1.2, 0.04, 0.9), P.plastic + P.fabric,
       {K: _o(0.3), L: _o(0.9, 1, 3), B: _o(0.7, 1, 2), T: _o(0.2)}, (WALL,), mount=(1.3, 1.6)),
    _c("Poster", "panel", (0.4, 0.01, 0.55), (0.6, 0.02, 0.9), P.plastic, {B: _o(0.4)}, (WALL,), mount=(1.3, 1.5)),
    _c("Mirror", "panel", (0.5, 0.03, 0.7), (0.8, 0.04, 1.0), P.glass, {B: _o(0.95), T: _o(1)}, (WALL,),
       near=("Sink", "Dresser"), mount=(1.1, 1.3)),
    # --- kitchen furniture and appliances -------------------------------------------------------
    _c("CounterTop", "counter", (0.9, 0.55, 0.86), (2.4, 0.65, 0.94), P.stone + P.wood,
       {K: _o(1, 3, 4), T: _o(1)}, (FLOOR,)),
    _c("Fridge", "fridge", (0.7, 0.65, 1.7), (0.9, 0.75, 1.95), P.white + P.metal, {K: _o(1)}, (FLOOR,),
       near=("CounterTop",)),
    _c("Cabinet", "cabinet", (0.6, 0.33, 0.6), (1.0, 0.38, 0.75), P.wood + P.white, {K: _o(0.9, 1, 3), T: _o(0.4)},
       (WALL,), near=("CounterTop",), mount=(1.45, 1.55)),
    _c("ShelvingUnit", "shelf", (0.7, 0.35, 1.4), (1.2, 0.45, 1.9), P.wood + P.white + P.metal,
       {K: _o(0.5), L: _o(0.7), B: _o(0.3)}, (FLOOR,)),
    _c("DiningTable", "table", (1.0, 0.8, 0.74), (1.6, 1.0, 0.78), P.wood + P.white, {K: _o(0.7)}, (FLOOR,),
       placement="open"),
    _c("Chair", "chair", (0.42, 0.45, 0.85), (0.5, 0.52, 1.0), P.wood + P.plastic,
       {K: _o(0.8, 2, 4), L: _o(0.6, 1, 3), B: _o(0.6)}, (FLOOR,), near=("DiningTable", "TableTop", "Desk"),
       placement="open"),
    _c("Stool", "stool", (0.35, 0.35, 0.6), (0.42, 0.42, 0.75), P.wood + P.metal + P.dark, {K: _o(0.5, 1, 3)},
       (FLOOR,), near=("CounterTop",), placement="open"),
    _c("GarbageCan", "cylinder", (0.3, 0.3, 0.4), (0.45, 0.45, 0.7), P.metal + P.plastic + P.dark,
       {K: _o(0.95), L: _o(0.9), B: _o(0.7), T: _o(0.9)}, (FLOOR,),
       near=("CounterTop", "Desk", "Toilet", "SideTable")),
    _c("Sink", "box", (0.5, 0.4, 0.08), (0.8, 0.5, 0.12), P.metal + P.white, {K: _o(1), T: _o(1)}, ("CounterTop",)),
    _c("Faucet", "faucet", (0.06, 0.14, 0.2), (0.08, 0.18, 0.3), P.metal, {K: _o(1), T: _o(1)}, ("Sink",), on="back"),
    _c("StoveBurner", "cooktop", (0.55, 0.5, 0.03), (0.75, 0.55, 0.05), P.dark + P.white, {K: _o(1)},
       ("CounterTop",), on="back"),
    _c("StoveKnob", "box", (0.04, 0.03, 0.04), (0.05, 0.04, 0.05), P.dark + P.metal, {K: _o(0.8, 2, 4)},
       ("CounterTop",), near=("StoveBurner",)),
    _c("Microwave", "box", (0.45, 0.35, 0.27), (0.6, 0.45, 0.35), P.metal + P.white + P.dark, {K: _o(0.95)},
       ("CounterTop", "ShelvingUnit"), on="back"),
    _c("Toaster", "box", (0.25, 0.15, 0.18), (0.32, 0.22, 0.22), P.metal + P.plastic[:2], {K: _o(0.95)},
       ("CounterTop",), near=("CoffeeMachine", "Microwave"), on="back"),
    _c("CoffeeMachine", "box", (0.2, 0.25, 0.3), (0.3, 0.35, 0.42), P.dark + P.metal + P.plastic[:1], {K: _o(0.95)},
       ("CounterTop",), on="back"),
    _c("Kettle", "bottle", (0.16, 0.16, 0.2), (0.22, 0.22, 0.26), P.metal + P.plastic, {K: _o(0.6)},
       ("StoveBurner", "CounterTop"), near=("StoveBurner",)),
    _c("Pot", "bowl", (0.22, 0.22, 0.14), (0.3, 0.3, 0.2), P.metal + P.dark, {K: _o(0.9)},
       ("StoveBurner", "CounterTop"), near=("StoveBurner",)),
    _c("Pan", "bowl", (0.25, 0.25, 0.05), (0.32, 0.32, 0.07), P.dark + P.metal, {K: _o(0.8)},
       ("StoveBurner", "CounterTop"), near=("StoveBurner",)),
    _c("Bowl", "bowl", (0.14, 0.14, 0.06), (0.22, 0.22, 0.1), P.white + P.plastic + P.glass,
       {K: _o(0.95, 1, 2), L: _o(0.9), B: _o(0.3)},
       ("CounterTop", "DiningTable", "CoffeeTable", "TableTop", "ShelvingUnit", "Desk")),
    _c("Plate", "cylinder", (0.2, 0.2, 0.02), (0.27, 0.27, 0.03), P.white + P.plastic, {K: _o(0.8, 1, 3)},
       SURFACES_SMALL_KITCHEN, near=("DiningTable", "Sink")),
    _c("Mug", "mug", (0.1, 0.08, 0.09), (0.13, 0.1, 0.12), P.white + P.plastic + P.dark, {K: _o(0.95, 1, 2)},
       SURFACES_SMALL_KITCHEN, near=("CoffeeMachine",)),
    _c("Cup", "cylinder", (0.07, 0.07, 0.09), (0.09, 0.09, 0.13), P.glass + P.white + P.plastic, {K: _o(0.95, 1, 2)},
       SURFACES_SMALL_KITCHEN, near=("Sink", "CoffeeMachine")),
    _c("Apple", "sphere", (0.07, 0.07, 0.07), (0.09, 0.09, 0.09), P.fruit, {K: _o(0.8)},
       ("CounterTop", "DiningTable"), near=("Bowl",)),
    _c("Tomato", "sphere", (0.07, 0.07, 0.07), (0.09, 0.09, 0.09), ("#d62d20", "#e03c31", "#b22222"), {K: _o(0.7)},
       ("CounterTop", "DiningTable"), near=("Lettuce",)),
    _c("Potato", "sphere", (0.07, 0.07, 0.07), (0.1, 0.1, 0.1), ("#b79268", "#c8a165", "#a67b5b"), {K: _o(0.6)},
       ("CounterTop",), near=("Pot",)),
    _c("Lettuce", "sphere", (0.14, 0.14, 0.14), (0.18, 0.18, 0.18), P.green, {K: _o(0.6)},
       ("CounterTop", "DiningTable"), near=("Fridge",)),
    _c("Egg", "sphere", (0.045, 0.045, 0.045), (0.055, 0.055, 0.055), ("#f5f5dc", "#f0e0c0", "#fffaf0"),
       {K: _o(0.6)}, ("CounterTop",), near=("Pan",)),
    _c("Bread", "box", (0.25, 0.12, 0.1), (0.32, 0.15, 0.13), ("#c68642", "#d2a15c", "#a0522d"), {K: _o(0.7)},
       ("CounterTop", "DiningTable"), near=("Toaster",)),
    _c("ButterKnife", "flat", (0.2, 0.02, 0.01), (0.23, 0.025, 0.015), P.metal, {K: _o(0.6)},
       ("CounterTop", "DiningTable"), near=("Bread", "Plate")),
    _c("Knife", "flat", (0.25, 0.03, 0.015), (0.32, 0.04, 0.02), P.metal, {K: _o(0.7)}, ("CounterTop",),
       near=("Bread", "Tomato")),
    _c("Fork", "flat", (0.17, 0.025, 0.01), (0.2, 0.03, 0.015), P.metal, {K: _o(0.7)}, ("CounterTop", "DiningTable"),
       near=("Plate",)),
    _c("Spoon", "flat", (0.15, 0.03, 0.01), (0.19, 0.04, 0.015), P.metal, {K: _o(0.7)},
       ("CounterTop", "DiningTable"), near=("Bowl", "Mug")),
    _c("Spatula", "flat", (0.28, 0.07, 0.02), (0.34, 0.09, 0.03), P.dark + P.metal, {K: _o(0.6)}, ("CounterTop",),
       near=("StoveBurner", "Pan")),
    _c("Ladle", "flat", (0.28, 0.08, 0.04), (0.34, 0.1, 0.06), P.metal + P.dark, {K: _o(0.5)}, ("CounterTop",),
       near=("Pot", "StoveBurner")),
    _c("SaltShaker", "cylinder", (0.04, 0.04, 0.09), (0.05, 0.05, 0.11), P.white + P.glass, {K: _o(0.7)},
       ("CounterTop", "DiningTable"), near=("StoveBurner",)),
    _c("PepperShaker", "cylinder", (0.04, 0.04, 0.09), (0.05, 0.05, 0.11), P.dark + P.glass, {K: _o(0.7)},
       ("CounterTop", "DiningTable"), near=("SaltShaker",)),
    _c("DishSponge", "box", (0.1, 0.07, 0.03), (0.12, 0.08, 0.04), ("#f4d03f", "#58d68d", "#ec7063"), {K: _o(0.9)},
       ("CounterTop",), near=("Sink",)),
    _c("PaperTowelRoll", "cylinder", (0.11, 0.11, 0.24), (0.13, 0.13, 0.28), P.white, {K: _o(0.6)}, ("CounterTop",),
       near=("Sink",)),
    _c("WineBottle", "bottle", (0.07, 0.07, 0.28), (0.09, 0.09, 0.33), ("#2e4d2e", "#4a1c2c", "#3b3b1f"),
       {K: _o(0.5), L: _o(0.2)}, ("CounterTop", "DiningTable", "ShelvingUnit", "TableTop")),
    _c("Bottle", "bottle", (0.06, 0.06, 0.2), (0.08, 0.08, 0.26), P.glass + P.plastic, {K: _o(0.5)},
       ("CounterTop", "DiningTable", "ShelvingUnit"), near=("Sink", "Fridge")),
    _c("SoapBottle", "bottle", (0.06, 0.06, 0.16), (0.08, 0.08, 0.22), P.plastic + P.white,
       {K: _o(0.8), T: _o(0.95, 1, 2)}, ("CounterTop", "Toilet"), near=("Sink",)),
    _c("SprayBottle", "bottle", (0.07, 0.06, 0.22), (0.09, 0.08, 0.28), P.plastic, {K: _o(0.3), T: _o(0.6)},
       ("CounterTop", "Toilet"), near=("Sink", "Toilet")),
    _c("Vase", "bottle", (0.1, 0.1, 0.18), (0.2, 0.2, 0.35), P.glass + P.plastic + P.white, {K: _o(0.4), L: _o(0.7)},
       ("ShelvingUnit", "DiningTable", "CoffeeTable", "SideTable", "TVStand", "TableTop")),
    # --- living room --------------------------------------------------------------------------
    _c("TVStand", "cabinet", (1.0, 0.4, 0.45), (1.6, 0.5, 0.6), P.wood + P.dark + P.white, {L: _o(1)}, (FLOOR,)),
    _c("Television", "television", (0.8, 0.25, 0.5), (1.3, 0.3, 0.8), P.dark, {L: _o(1), B: _o(0.3)},
       ("TVStand", "Dresser"), on="back"),
    _c("Sofa", "sofa", (1.7, 0.85, 0.8), (2.3, 1.0, 0.95), P.fabric, {L: _o(1)}, (FLOOR,), near=("Television",),
       near_distance=2.5, placement="open", in_front=True),
    _c("ArmChair", "sofa", (0.8, 0.8, 0.85), (1.0, 0.95, 1.0), P.fabric, {L: _o(0.7), B: _o(0.2)}, (FLOOR,),
       near=("CoffeeTable", "Sofa"), near_distance=0.45, placement="open"),
    _c("CoffeeTable", "table", (0.9, 0.5, 0.4), (1.3, 0.7, 0.48), P.wood + P.glass, {L: _o(1)}, (FLOOR,),
       near=("Sofa",), near_distance=0.45, placement="open", in_front=True),
    _c("TableTop", "table", (1.0, 0.7, 0.72), (1.5, 0.9, 0.78), P.wood + P.white, {L: _o(0.95)}, (FLOOR,),
       near=("Sofa",), near_distance=1.2, placement="open"),
    _c("SideTable", "table", (0.4, 0.4, 0.5), (0.55, 0.5, 0.65), P.wood + P.white, {L: _o(0.8), B: _o(1, 1, 2)},
       (FLOOR,), near=("Bed", "Sofa")),
    _c("Ottoman", "box", (0.45, 0.45, 0.38), (0.7, 0.7, 0.45), P.fabric, {L: _o(0.5)}, (FLOOR,),
       near=("ArmChair", "Sofa"), near_distance=0.3, placement="open"),
    _c("FloorLamp", "lamp", (0.3, 0.3, 1.4), (0.45, 0.45, 1.8), P.white + P.fabric, {L: _o(0.8), B: _o(0.4)},
       (FLOOR,), near=("Sofa", "ArmChair", "Bed")),
    _c("HousePlant", "plant", (0.3, 0.3, 0.5), (0.5, 0.5, 1.1), P.green, {K: _o(0.3), L: _o(0.8), B: _o(0.95)},
       (FLOOR,)),
    _c("WateringCan", "bottle", (0.14, 0.14, 0.2), (0.18, 0.18, 0.28), P.plastic + P.metal, {L: _o(0.4)}, (FLOOR,),
       near=("HousePlant",)),
    _c("Pillow", "box", (0.4, 0.25, 0.12), (0.55, 0.35, 0.18), P.fabric + P.white, {L: _o(1, 1, 3), B: _o(1, 1, 2)},
       ("Sofa", "Bed", "ArmChair"), on="back"),
    _c("Laptop", "laptop", (0.3, 0.22, 0.2), (0.38, 0.26, 0.24), P.dark + P.metal, {L: _o(0.95), B: _o(0.7)},
       ("Sofa", "CoffeeTable", "TableTop", "Desk", "Bed"), near=("Sofa", "Desk")),
    _c("RemoteControl", "flat", (0.05, 0.15, 0.02), (0.06, 0.2, 0.03), P.dark, {L: _o(0.9, 1, 2)},
       ("Sofa", "CoffeeTable", "TVStand"), near=("Television", "Sofa")),
    _c("Box", "box", (0.3, 0.25, 0.2), (0.5, 0.4, 0.35), P.cardboard, {L: _o(0.95), B: _o(0.5)},
       (FLOOR, "ShelvingUnit", "CoffeeTable", "TableTop")),
    _c("Newspaper", "flat", (0.28, 0.22, 0.02), (0.34, 0.28, 0.03), P.paper, {L: _o(0.6)},
       ("CoffeeTable", "Sofa", "TableTop"), near=("Sofa",)),
    _c("Book", "box", (0.15, 0.22, 0.03), (0.2, 0.28, 0.05), P.plastic + P.fabric,
       {L: _o(0.8, 1, 2), B: _o(1, 1, 3)}, SURFACES_LIVING + SURFACES_BEDROOM + ("Bed",), near=("Lamp",)),
    _c("Statue", "bottle", (0.1, 0.1, 0.2), (0.18, 0.18, 0.4), P.stone + P.metal, {L: _o(0.5)},
       ("ShelvingUnit", "TVStand", "SideTable", "CoffeeTable")),
    _c("Candle", "cylinder", (0.06, 0.06, 0.08), (0.1, 0.1, 0.2), P.white + P.plastic[:3], {L: _o(0.5), T: _o(0.4)},
       ("CoffeeTable", "SideTable", "TVStand", "CounterTop", "TableTop")),
    _c("TissueBox", "box", (0.2, 0.11, 0.08), (0.24, 0.13, 0.12), P.white + P.plastic,
       {L: _o(0.4), B: _o(0.3), T: _o(0.3)}, ("CoffeeTable", "SideTable", "CounterTop", "Toilet")),
    _c("CreditCard", "flat", (0.085, 0.054, 0.005), (0.09, 0.058, 0.008), P.plastic + P.metal,
       {L: _o(0.4), B: _o(0.4)}, ("CoffeeTable", "SideTable", "Desk", "Dresser", "TableTop")),
    _c("KeyChain", "flat", (0.05, 0.04, 0.02), (0.08, 0.05, 0.03), P.metal, {L: _o(0.4), B: _o(0.4)},
       ("SideTable", "Dresser", "CoffeeTable", "TVStand")),
    _c("Watch", "flat", (0.04, 0.06, 0.015), (0.05, 0.08, 0.02), P.metal + P.dark, {L: _o(0.3), B: _o(0.5)},
       ("SideTable", "Dresser", "CoffeeTable"), near=("AlarmClock",)),
    _c("DeskLamp", "lamp", (0.15, 0.15, 0.35), (0.25, 0.25, 0.5), P.white + P.dark + P.plastic,
       {L: _o(0.4), B: _o(0.6)}, ("Desk", "SideTable", "Dresser"), on="back"),
    _c("DogBed", "box", (0.6, 0.5, 0.12), (0.8, 0.6, 0.18), P.fabric, {L: _o(0.2)}, (FLOOR,)),
    _c("VacuumCleaner", "bottle", (0.28, 0.28, 0.9), (0.32, 0.32, 1.1), P.plastic + P.dark,
       {L: _o(0.15), B: _o(0.15)}, (FLOOR,)),
    # --- bedroom ------------------------------------------------------------------------------
    _c("Bed", "bed", (1.4, 2.0, 1.0), (1.8, 2.1, 1.2), P.white + P.fabric, {B: _o(1)}, (FLOOR,)),
    _c("Dresser", "cabinet", (0.9, 0.45, 0.8), (1.4, 0.55, 1.0), P.wood + P.white, {L: _o(0.3), B: _o(0.9)}, (FLOOR,)),
    _c("Desk", "table", (1.0, 0.55, 0.74), (1.4, 0.7, 0.78), P.wood + P.white, {L: _o(0.2), B: _o(0.8)}, (FLOOR,)),
    _c("Shelf", "box", (0.6, 0.22, 0.03), (1.0, 0.28, 0.04), P.wood + P.white, {L: _o(0.3), B: _o(0.5)}, (WALL,),
       near=("Desk",), mount=(1.2, 1.5)),
    _c("Safe", "box", (0.35, 0.35, 0.35), (0.45, 0.45, 0.5), P.dark + P.metal, {B: _o(0.2)}, (FLOOR,)),
    _c("Lamp", "lamp", (0.2, 0.2, 0.4), (0.3, 0.3, 0.6), P.white + P.fabric, {B: _o(0.95, 1, 2), L: _o(0.3)},
       ("SideTable", "Dresser", "Desk"), near=("Bed",), on="back"),
    _c("AlarmClock", "box", (0.12, 0.07, 0.08), (0.16, 0.09, 0.11), P.plastic + P.dark, {B: _o(0.95)},
       ("SideTable", "Dresser", "Desk"), near=("Bed",)),
    _c("CD", "flat", (0.12, 0.12, 0.01), (0.14, 0.14, 0.015), P.metal + P.plastic, {B: _o(0.9, 1, 2)},
       ("Desk", "Dresser", "SideTable", "Shelf"), near=("Laptop",)),
    _c("CellPhone", "flat", (0.07, 0.14, 0.01), (0.08, 0.16, 0.012), P.dark + P.metal, {B: _o(0.9), L: _o(0.4)},
       ("SideTable", "Desk", "Dresser", "Bed", "Sofa"), near=("Bed", "Laptop")),
    _c("Pen", "flat", (0.13, 0.012, 0.012), (0.15, 0.015, 0.015), P.plastic + P.dark, {B: _o(0.6)},
       ("Desk", "SideTable", "Dresser"), near=("Book",)),
    _c("Pencil", "flat", (0.15, 0.01, 0.01), (0.19, 0.012, 0.012), ("#f1c40f", "#e67e22"), {B: _o(0.5)}, ("Desk",),
       near=("Pen", "Book")),
    _c("TeddyBear", "sphere", (0.25, 0.25, 0.25), (0.35, 0.35, 0.35), ("#8b5a2b", "#d2b48c", "#f5f5dc"),
       {B: _o(0.4)}, ("Bed",), near=("Pillow",)),
    _c("BaseballBat", "flat", (0.75, 0.07, 0.07), (0.85, 0.08, 0.08), P.wood + P.metal, {B: _o(0.3)}, (FLOOR,)),
    _c("TennisRacket", "flat", (0.6, 0.26, 0.03), (0.7, 0.28, 0.04), P.plastic, {B: _o(0.3)}, (FLOOR,)),
    _c("Dumbbell", "flat", (0.25, 0.1, 0.1), (0.32, 0.12, 0.12), P.dark + P.metal, {B: _o(0.3, 1, 2)}, (FLOOR,)),
    _c("LaundryHamper", "cylinder", (0.4, 0.4, 0.5), (0.5, 0.5, 0.65), P.white + P.wood + P.plastic,
       {B: _o(0.5), T: _o(0.3)}, (FLOOR,)),
    # --- bathroom -----------------------------------------------------------------------------
    _c("Toilet", "toilet", (0.4, 0.65, 0.75), (0.45, 0.72, 0.82), P.white, {T: _o(1)}, (FLOOR,),
       near=("CounterTop",), near_distance=0.4),
    _c("ToiletPaperHanger", "flat", (0.14, 0.06, 0.03), (0.16, 0.08, 0.04), P.metal, {T: _o(1)}, (WALL,),
       near=("Toilet",), mount=(0.6, 0.75)),
    _c("ToiletPaper", "cylinder", (0.11, 0.11, 0.1), (0.12, 0.12, 0.12), P.white, {T: _o(1)}, ("ToiletPaperHanger",),
       on="hang"),
    _c("Bathtub", "tub", (1.4, 0.7, 0.5), (1.7, 0.8, 0.6), P.white, {T: _o(0.7)}, (FLOOR,)),
    _c("ShowerCurtain", "panel", (0.8, 0.03, 1.3), (1.2, 0.04, 1.5), P.fabric + P.white, {T: _o(0.5)}, (WALL,),
       near=("Bathtub",), mount=(0.65, 0.75)),
    _c("ShowerHead", "cylinder", (0.1, 0.1, 0.08), (0.14, 0.14, 0.1), P.metal, {T: _o(0.7)}, (WALL,),
       near=("Bathtub",), mount=(1.8, 2.0)),
    _c("TowelHolder", "flat", (0.5, 0.07, 0.03), (0.7, 0.08, 0.04), P.metal, {T: _o(1)}, (WALL,), near=("Bathtub",),
       mount=(1.3, 1.45)),
    _c("Towel", "panel", (0.4, 0.03, 0.4), (0.6, 0.04, 0.6), P.fabric + P.white, {T: _o(1)}, ("TowelHolder",),
       on="hang"),
    _c("HandTowelHolder", "flat", (0.22, 0.06, 0.03), (0.28, 0.07, 0.04), P.metal, {T: _o(0.8)}, (WALL,),
       near=("Sink",), mount=(1.35, 1.45)),
    _c("HandTowel", "panel", (0.2, 0.02, 0.22), (0.26, 0.03, 0.3), P.fabric + P.white, {T: _o(0.8)},
       ("HandTowelHolder",), on="hang"),
    _c("SoapBar", "box", (0.08, 0.05, 0.025), (0.09, 0.06, 0.035), P.white + P.plastic, {T: _o(0.7)},
       ("CounterTop",), near=("Sink",)),
    _c("Cloth", "flat", (0.25, 0.25, 0.01), (0.32, 0.32, 0.015), P.fabric, {T: _o(0.5), K: _o(0.3)}, ("CounterTop",),
       near=("Sink",)),
    _c("Plunger", "bottle", (0.12, 0.12, 0.42), (0.14, 0.14, 0.5), P.dark + P.plastic[:1], {T: _o(0.6)}, (FLOOR,),
       near=("Toilet",)),
    _c("ScrubBrush", "bottle", (0.1, 0.1, 0.33), (0.12, 0.12, 0.4), P.white + P.plastic, {T: _o(0.6)}, (FLOOR,),
       near=("Toilet",)),
    _c("BathMat", "flat", (0.5, 0.4, 0.01), (0.8, 0.5, 0.015), P.fabric, {T: _o(0.5)}, (FLOOR,),
       near=("Bathtub", "Sink")),
)
# fmt: on

CLASS_NAMES: tuple[str, ...] = tuple(c.name for c in CLASSES)
CLASS_INDEX: dict[str, int] = {name: i for i, name in enumerate(CLASS_NAMES)}
_BY_NAME: dict[str, ObjectClass] = {c.name: c for c in CLASSES}


def get_class(name: str) -> ObjectClass:
    """The class row for `name`; an unknown name is an error that lists the known ones."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown object class {name!r}; known classes: {', '.join(CLASS_NAMES)}") from None


def check_room_type(room: str) -> str:
    if room not in ROOM_TYPES:
        raise ValueError(f"unknown room type {room!r}; allowed: {', '.join(ROOM_TYPES)}")
    return room


def classes_in(room: str) -> tuple[ObjectClass, ...]:
    check_room_type(room)
    return tuple(c for c in CLASSES if room in c.rooms)


def placement_level(cls: ObjectClass, _seen: frozenset[str] = frozenset()) -> int:
    """Generation order: a class is placed after every class it stands on or is placed near."""
    if cls.name in _seen:
        raise ValueError(f"class table has a support/near cycle through {cls.name}")
    deps = [get_class(n) for n in (*cls.carriers, *cls.near)]
    return max((placement_level(d, _seen | {cls.name}) + 1 for d in deps), default=0)


def validate_table() -> list[str]:
    """Every inconsistency in the table, as readable lines (empty when the table is sound)."""
    problems = []
    for c in CLASSES:
        if c.shape not in SHAPES:
            problems.append(f"{c.name}: unknown shape {c.shape!r}")
        if any(lo > hi for lo, hi in zip(c.size_min, c.size_max)) or min(c.size_min) <= 0:
            problems.append(f"{c.name}: bad size range {c.size_min}..{c.size_max}")
        for room, occ in c.rooms.items():
            if room not in ROOM_TYPES or not 0 < occ.probability <= 1 or not 1 <= occ.low <= occ.high:
                problems.append(f"{c.name}: bad occurrence {room}: {occ}")
        for name in (*c.carriers, *c.near):
            if name not in _BY_NAME:
                problems.append(f"{c.name}: refers to unknown class {name}")
        for carrier in c.carriers:
            if carrier in _BY_NAME and not _BY_NAME[carrier].surfaces and c.on != "hang":
                problems.append(f"{c.name}: carrier {carrier} has no surface")
        if c.placement not in ("wall", "open") or c.on not in ("on", "back", "hang"):
            problems.append(f"{c.name}: bad placement {c.placement!r}/{c.on!r}")
        if c.in_front and (c.placement != "open" or not c.on_floor or not c.near):
            problems.append(f"{c.name}: in_front needs a free-standing floor class with a near object")
        if len(set(c.palette)) != len(c.palette) or not c.palette:
            problems.append(f"{c.name}: palette must be non-empty without repeats")
    if not problems:
        for c in CLASSES:
            try:
                placement_level(c)
            except ValueError as e:
                problems.append(str(e))
    return problems
