"""A scene summary as plain data: what `ctxnav scene --json` prints."""

from __future__ import annotations

from ctxnav.world.scene import Scene
from ctxnav.world.task import EpisodeSampler, TaskConfig


def scene_summary(scene: Scene, task: TaskConfig = TaskConfig()) -> dict:
    """Classes and objects present (and any fixture missing), reachable positions, state count and
    the targets available (known and unseen lists, with the reason any was dropped). Renders all
    states if needed."""
    lay = scene.layout
    targets: dict[str, dict] = {}
    for which in ("known", "unseen"):
        sampler = EpisodeSampler([scene], which, task, require_tasks=False)
        available = {
            tm.target: {
                "visible_states": int(tm.visible.sum()),
                "start_states": len(starts),
                "max_shortest_path": int(tm.path_length.max()),
            }
            for _, tm, starts in sampler.tasks
        }
        targets[which] = {"available": available, "dropped": {t: reason for _, t, reason in sampler.dropped}}
    return {
        "scene": scene.name,
        "room_type": lay.room_type,
        "index": lay.index,
        "size_m": [lay.width, lay.depth, lay.height],
        "classes_present": lay.classes_present(),
        "objects": [
            {
                "class": i.cls,
                "position": [round(i.x, 3), round(i.y, 3), round(i.z, 3)],
                "size": list(i.size),
                "on": lay.instances[i.carrier].cls if i.carrier is not None else None,
            }
            for i in lay.instances
        ],
        "skipped": lay.skipped,
        "missing_fixtures": lay.missing_fixtures,  # a room type's fixtures that found no spot (normally none)
        "grid_step_m": scene.graph.config.grid_step,
        "reachable_positions": scene.graph.num_positions,
        "states": scene.num_states,
        "targets": targets,
    }
