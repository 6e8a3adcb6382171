"""Are the generator's placement rules semantic? For each target, the mean semantic cosine (the
committed all-MiniLM-L6-v2 table) to the classes the class table relates it to (what it stands
near or on, and what stands near or on it, in that room type) against the room's other classes.

Run from the repository root (the output is table_relations.txt beside this file):
    .venv/bin/python docs/evidence/issue10/context/table_relations.py
"""

import numpy as np

from ctxnav.context.embeddings import EmbeddingConfig, load_embedding
from ctxnav.world.classes import CLASS_INDEX, CLASSES
from ctxnav.world.rooms import targets_for

cosine = load_embedding(EmbeddingConfig(name="semantic")).cosine
by_name = {c.name: c for c in CLASSES}
related_means, other_means = [], []
for room in ("kitchen", "living_room", "bedroom", "bathroom"):
    for target in targets_for(room) + targets_for(room, "unseen"):
        cls = by_name[target]
        related = (
            set(cls.near) | set(cls.support) | {o.name for o in CLASSES if target in o.near or target in o.support}
        )
        related = sorted(r for r in related if r in CLASS_INDEX and room in by_name[r].rooms)
        pool = [o.name for o in CLASSES if room in o.rooms and o.name != target]
        row = cosine[CLASS_INDEX[target]]
        rel = [row[CLASS_INDEX[r]] for r in related]
        other = [row[CLASS_INDEX[o]] for o in pool if o not in related]
        top = sorted(pool, key=lambda o: -row[CLASS_INDEX[o]])[:4]
        if rel:
            related_means.append(np.mean(rel))
            other_means.append(np.mean(other))
        print(
            f"{room:12s} {target:14s} related {np.mean(rel) if rel else float('nan'):.2f} ({len(rel)})"
            f"  other {np.mean(other):.2f} ({len(other)})  most similar: {', '.join(top)}"
        )
print(f"mean over targets: related {np.mean(related_means):.3f}, other {np.mean(other_means):.3f}")
