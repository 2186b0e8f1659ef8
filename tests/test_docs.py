"""Every code block of the documentation site runs as written (budgets cut to tiny ones where a block trains).

Python blocks run in order, one namespace a page; ``bash`` blocks' ``selfplay`` lines run through the CLI with
the README tests' tiny budgets, in order, in one folder a page; a ``toml`` block is an experiment file and
loads; the install and quickstart lines are the README's own (tests/test_readme.py runs those). ``text``
blocks are not code (a cluster's address, a file layout).
"""

import contextlib
import os
import re
import shlex
from pathlib import Path

import pytest

from envs.registry import _ENTRIES
from selfplay.commands.cli import main
from selfplay.commands.experiment import load_experiment
from tests.conftest import TINY
from tests.test_readme import README, tiny_budget

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = sorted(p for p in DOCS.rglob("*.md") if p.parent.name != "reference")
GUIDES = [DOCS / "index.md", DOCS / "getting-started.md", DOCS / "games.md", *sorted((DOCS / "guides").glob("*.md"))]
"""The pages whose code a user runs as it stands (the others' blocks are benchmarks' commands, hours long)."""
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.DOTALL | re.MULTILINE)
KINDS = ("python", "bash", "toml", "text")


def blocks(page: Path) -> list[tuple[str, str]]:
    """The page's fenced code blocks: (language, code)."""
    return [(m.group(1), m.group(2)) for m in FENCE.finditer(page.read_text())]


@contextlib.contextmanager
def inside(folder: Path):
    here = Path.cwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(here)


def test_every_block_says_its_language():
    unnamed = [f"{p.relative_to(DOCS)}: {code[:40]!r}" for p in PAGES for lang, code in blocks(p) if lang not in KINDS]
    assert unnamed == []


@pytest.mark.slow(20)
@pytest.mark.parametrize(
    "page", [p for p in GUIDES if any(lang in ("python", "bash") for lang, _ in blocks(p))], ids=lambda p: p.stem
)
def test_the_pages_code_runs(page, tmp_path):
    readme = README.read_text()
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    known = set(_ENTRIES)
    with inside(tmp_path):
        try:
            for lang, code in blocks(page):
                if lang == "python":
                    exec(compile(code, str(page), "exec"), namespace)
                elif lang == "bash":
                    for line in code.splitlines():
                        if line.startswith((".venv/bin/", "python3 -m venv")):
                            assert line in readme, f"{line!r}: not the README's (tests/test_readme.py runs those)"
                        elif line.startswith("selfplay "):
                            argv = shlex.split(line, comments=True)[1:]
                            assert main(tiny_budget(argv, list(TINY))) == 0, line
                        else:
                            assert not line.strip(), f"{line!r}: a bash block holds selfplay commands only"
        finally:
            for name in set(_ENTRIES) - known:  # a page that registers a game leaves the registry as it was
                del _ENTRIES[name]


@pytest.mark.parametrize(
    "page", [p for p in GUIDES if any(lang == "toml" for lang, _ in blocks(p))], ids=lambda p: p.stem
)
def test_the_pages_experiment_files_load(page, tmp_path):
    for k, (lang, code) in enumerate(blocks(page)):
        if lang == "toml":
            path = tmp_path / f"block{k}.toml"
            path.write_text(code)
            load_experiment(path)
