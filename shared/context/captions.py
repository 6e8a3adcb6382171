"""Region captions: the sentences the spatial embeddings are trained on.

The paper trained word2vec on Visual Genome's region captions ("sponge on the counter next to the
sink"), written by people about photographs: a corpus independent of the scenes it was used in. Our
rooms have no captions, so we write what a person looking at a train scene would: one caption per
placed instance saying what it stands on and which other classes are nearest, and one saying which
room it is in. Tokens are the exact class names ("DishSponge" is one word), so every class is one
vocabulary entry and its vector is the class embedding.

Only TRAIN scenes are read: captions describe co-occurrence the agent may learn from; reading a
validation or test scene would leak its arrangement into the embedding. Every instance of a layout
is captioned: they are what is physically in the room, and a person there sees them all (in the
cached kitchen train scenes every instance shows in some state's view; docs/embeddings.md). These
captions read nothing but the layouts: the class names, carriers, positions, boxes and room type of
the instances placed, never the class table's rooms, supports or near classes.

`observed_captions` is the default corpus (embedding `spatial`). `general_caption` writes one caption
per class straight from the class table the generator reads (its rooms, supports and near classes);
the corpus of `spatial_table` adds those, so that embedding is told the generator's own rules, even
for classes and pairs the train scenes do not show: knowledge an independent corpus would not hold.
It is kept as an option, for comparison (docs/embeddings.md measures how much the two differ).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ctxnav.world.classes import CLASSES, FLOOR, ROOM_TYPES, WALL, ObjectClass
from ctxnav.world.layout import SceneLayout, generate_layout
from ctxnav.world.rooms import Splits

Caption = tuple[str, ...]
ON, NEAR, IN = "on", "near", "in"


def box_gaps(a: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """3-D gap (metres) between box `a` (6: x0, y0, z0, x1, y1, z1) and each of `boxes` (N, 6).

    0 where they touch or overlap. 3-D rather than floor distance, so a painting high above the sofa
    is not "near" it the way a cushion on it is."""
    below = np.maximum(boxes[:, :3] - a[3:], 0.0)
    above = np.maximum(a[:3] - boxes[:, 3:], 0.0)
    return np.linalg.norm(np.maximum(below, above), axis=1)


def _support_word(layout: SceneLayout, index: int) -> str:
    """What the instance stands on, as seen in the layout: its carrier's class, else "floor" if its
    bottom is at floor level (a door too), else "wall" (mounted above the floor)."""
    inst = layout.instances[index]
    if inst.carrier is not None:
        return layout.instances[inst.carrier].cls
    return FLOOR if inst.z == 0.0 else WALL


def _nearest_classes(layout: SceneLayout, boxes: np.ndarray, index: int, radius: float, count: int) -> list[str]:
    """Distinct classes of the nearest other instances within `radius`, nearest first.

    The instance's own class and its carrier (already said with "on") are left out, so the few
    slots go to neighbours; ties (several objects touching) break by instance order, which is
    deterministic."""
    inst = layout.instances[index]
    gaps = box_gaps(boxes[index], boxes)
    skip = {inst.cls, _support_word(layout, index)}
    names: list[str] = []
    for j in np.argsort(gaps, kind="stable"):
        if gaps[j] > radius or len(names) == count:
            break
        cls = layout.instances[j].cls
        if cls not in skip and cls not in names:
            names.append(cls)
    return names


def scene_captions(layout: SceneLayout, near_radius: float, near_count: int) -> list[Caption]:
    """Two captions per instance: `X on Y near A B C` and `X in room`."""
    boxes = np.array([i.aabb for i in layout.instances], dtype=np.float64).reshape(-1, 6)
    captions: list[Caption] = []
    for k, inst in enumerate(layout.instances):
        near = _nearest_classes(layout, boxes, k, near_radius, near_count)
        captions.append((inst.cls, ON, _support_word(layout, k), *((NEAR, *near) if near else ())))
        captions.append((inst.cls, IN, layout.room_type))
    return captions


def general_caption(cls: ObjectClass) -> Caption:
    """`X in rooms on supports near classes`, straight from the class table row."""
    near = (NEAR, *cls.near) if cls.near else ()
    return (cls.name, IN, *cls.rooms, ON, *cls.support, *near)


@lru_cache(maxsize=8)
def observed_captions(train_scenes: int, near_radius: float, near_count: int) -> tuple[Caption, ...]:
    """The captions of every train scene of every room type, room type by room type.

    Cached per process because building the layouts takes about 0.1 s a scene."""
    captions: list[Caption] = []
    for room in ROOM_TYPES:
        for index in Splits(train_scenes=train_scenes).indices("train"):
            captions.extend(scene_captions(generate_layout(room, index), near_radius, near_count))
    return tuple(captions)


def train_captions(train_scenes: int, near_radius: float, near_count: int, class_table: bool) -> tuple[Caption, ...]:
    """The whole training corpus: the observed captions, after the general captions if `class_table`."""
    general = tuple(general_caption(c) for c in CLASSES) if class_table else ()
    return general + observed_captions(train_scenes, near_radius, near_count)
