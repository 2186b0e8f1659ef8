"""House rules the linters do not check: short functions outside the games and the tests, exact pins, documented
public API (SB3's ``:param:`` style)."""

import ast
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 60
CHECKED = ("selfplay", "tournaments", "benchmarks")  # every package and script but envs/ and tests/


def _lengths(node: ast.AST, prefix: str, out: dict[str, int]) -> None:
    """Every function under ``node``, nested ones and methods too: ``prefix + qualified.name`` -> lines."""
    for child in ast.iter_child_nodes(node):
        name = prefix
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            name = f"{prefix}{child.name}" if prefix.endswith(":") else f"{prefix}.{child.name}"
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
            assert child.end_lineno is not None
            out[name] = child.end_lineno - child.lineno + 1 - _docstring_lines(child)  # def through end, no decorators
        _lengths(child, name, out)


def _docstring_lines(function: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """How many lines the function's docstring spans (0 without one): documentation does not make a function long."""
    first = function.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        assert first.end_lineno is not None
        return first.end_lineno - first.lineno + 1
    return 0


def function_lengths() -> dict[str, int]:
    """``path:qualified.name`` -> lines from the ``def`` line through the function's last line, less its docstring."""
    lengths: dict[str, int] = {}
    for folder in CHECKED:
        for path in sorted((ROOT / folder).rglob("*.py")):
            _lengths(ast.parse(path.read_text()), f"{path.relative_to(ROOT)}:", lengths)
    return lengths


def test_the_walk_finds_functions_methods_and_nested_functions():
    lengths = function_lengths()
    assert {
        "selfplay/commands/train.py:train",
        "selfplay/engine.py:Engine.run",
        "selfplay/commands/train.py:_checkpoint_saver.save",
    } <= set(lengths)
    assert not any(name.startswith(("envs/", "tests/")) for name in lengths)


def test_no_function_outside_envs_and_tests_is_longer_than_60_lines():
    long = {name: n for name, n in function_lengths().items() if n > MAX_LINES}
    assert long == {}, f"functions over {MAX_LINES} lines: split them into named steps"


def _name(requirement: str) -> str:
    """The distribution name of a requirement or pin, normalised (PEP 503)."""
    name = re.split(r"[<>=!~\[; ]", requirement.strip(), maxsplit=1)[0]
    return re.sub(r"[-_.]+", "-", name).lower()


def test_constraints_pin_every_direct_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    direct = {_name(r) for r in project["dependencies"] + extras["test"] + extras["docs"]}  # what the README installs
    lines = [line.split("#")[0].strip() for line in (ROOT / "constraints.txt").read_text().splitlines()]
    pins = {_name(line): line.split("==")[1] for line in lines if line}
    assert all("==" in line for line in lines if line), "constraints.txt holds exact pins only"
    assert direct == set(pins)


def test_every_public_function_and_class_has_a_docstring():
    """The public API (names without a leading underscore, outside function bodies) of the packages says what each
    piece does."""
    bare = []

    def walk(node, path: Path, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                if not child.name.startswith("_") and ast.get_docstring(child) is None:
                    bare.append(f"{path.relative_to(ROOT)}:{child.lineno} {prefix}{child.name}")
                if isinstance(child, ast.ClassDef):
                    walk(child, path, f"{prefix}{child.name}.")

    for package in ("selfplay", "tournaments", "envs"):
        for path in sorted((ROOT / package).rglob("*.py")):
            walk(ast.parse(path.read_text()), path, "")
    assert bare == []


def _parameters(function: ast.FunctionDef | ast.AsyncFunctionDef) -> list[str]:
    """The names a caller passes, in order: every argument but ``self``/``cls``, ``*args`` and ``**kwargs`` too."""
    args = function.args
    names = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
    names += [a.arg for a in (args.vararg, args.kwarg) if a is not None]
    return [name for name in names if name not in ("self", "cls")]


def undocumented_parameters(source: str, where: str = "") -> list[str]:
    """``where:line name(parameter, ...)`` for each public function or method (public classes' too, ``__init__``
    included) whose docstring lacks a ``:param name:`` line for one of its parameters. A constructor's parameters may be
    documented in its class's docstring instead, as SB3 does."""
    missing: list[str] = []

    def walk(node: ast.AST, prefix: str, class_doc: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef) and not child.name.startswith("_"):
                walk(child, f"{prefix}{child.name}.", ast.get_docstring(child) or "")
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if child.name.startswith("_") and child.name != "__init__":
                    continue
                doc = (ast.get_docstring(child) or "") + (class_doc if child.name == "__init__" else "")
                bare = [name for name in _parameters(child) if f":param {name}:" not in doc]
                if bare:
                    missing.append(f"{where}:{child.lineno} {prefix}{child.name}({', '.join(bare)})")

    walk(ast.parse(source), "", "")
    return missing


def test_the_parameter_check_reads_functions_methods_and_constructors():
    source = '''
def good(a, *rest, b=1, **extra):
    """Adds.

    :param a: one
    :param rest: more
    :param b: two
    :param extra: options
    """
def bad(a, b):
    """:param a: one"""
def _private(a):
    """No params needed."""
class Thing:
    """A thing.

    :param size: metres
    """
    def __init__(self, size):
        pass
    def method(self, x):
        """Nothing about x."""
'''
    assert undocumented_parameters(source) == [":10 bad(b)", ":21 Thing.method(x)"]


def test_every_public_function_documents_its_parameters():
    """SB3's docstring style: each parameter of the public API has its ``:param name:`` line."""
    missing = []
    for package in ("selfplay", "tournaments", "envs"):
        for path in sorted((ROOT / package).rglob("*.py")):
            missing += undocumented_parameters(path.read_text(), str(path.relative_to(ROOT)))
    assert missing == []
