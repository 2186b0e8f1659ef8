"""Imports point one way: commands -> tournaments -> the training core -> the games, never back."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = (
    "selfplay.cli",
    "selfplay.train",
    "selfplay.experiment",
    "selfplay.play",
    "selfplay.reports",
    "selfplay.__main__",
)
LAYERS = {"games": 0, "core": 1, "tournaments": 2, "commands": 3}


def layer(module: str) -> str:
    if module.split(".")[0] == "envs":
        return "games"
    if module.split(".")[0] == "tournaments":
        return "tournaments"
    if any(module == c or module.startswith(c + ".") for c in COMMANDS):
        return "commands"
    return "core"


def modules() -> dict[str, Path]:
    found = {}
    for package in ("envs", "selfplay", "tournaments"):
        for path in (ROOT / package).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


def imports(path: Path, top_level_only: bool) -> set[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else ast.walk(tree)
    out = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def test_no_module_imports_from_a_higher_layer():
    known = modules()
    upward = []
    for name, path in known.items():
        for target in imports(path, top_level_only=False) & set(known):
            if LAYERS[layer(target)] > LAYERS[layer(name)]:
                upward.append(f"{name} ({layer(name)}) imports {target} ({layer(target)})")
    assert upward == []


def test_no_module_level_import_cycle():
    known = modules()
    graph = {name: imports(path, top_level_only=True) & set(known) - {name} for name, path in known.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in graph[node]:
            assert state.get(nxt) != 1, " -> ".join([*trail, node, nxt])
            if nxt not in state:
                visit(nxt, [*trail, node])
        state[node] = 2

    for name in graph:
        if name not in state:
            visit(name, [])
