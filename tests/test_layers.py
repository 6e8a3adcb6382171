"""Imports only go down the layers of docs/architecture.md: the common code never imports a service, the
learning core knows nothing of the experiment above it, and no service imports another."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).parent.parent
# ctxnav.<first name> -> its layer; a module may import its own layer and those below it.
LAYERS = {
    "config": 0, "storage": 0, "progress": 0,
    "world": 1, "perception": 2, "context": 3, "models": 4, "learning": 5,
    "experiment": 6, "metrics": 6, "evaluation": 7, "training": 7,
    "wire": 8, "replay": 8, "video": 8, "service": 9, "benchmarks": 9, "reproduce": 9, "human": 9,
    "services": 10,
}  # fmt: skip
SERVICES = ("actor", "learner", "evaluator", "router")  # the processes: none imports another


def ctxnav_imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("ctxnav"):
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names if a.name.startswith("ctxnav"))
    return names


def layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS[parts[1]] if len(parts) > 1 else 0


def test_the_common_code_imports_only_down():
    for path in sorted((REPO / "shared").rglob("*.py")):
        own = ".".join(("ctxnav", *path.relative_to(REPO / "shared").with_suffix("").parts))
        for name in ctxnav_imports(path):
            assert layer(name) <= layer(own) and not name.startswith("ctxnav.services"), f"{own} imports {name}"


def test_no_service_imports_another():
    for service in SERVICES:
        folder = REPO / "services" / service
        paths = sorted(folder.glob("*.py")) if folder.is_dir() else [REPO / "services" / f"{service}.py"]
        for path in paths:
            for name in ctxnav_imports(path):
                others = [s for s in SERVICES if s != service]
                assert not any(name.startswith(f"ctxnav.services.{s}") for s in others), f"{path} imports {name}"
