"""The import layout of the CLI and the survey package, read from the source with ``ast``
(every import, also those inside functions): one direction only, no cycles.

* nothing in ``nearbit.cli`` imports ``nearbit.cli.main`` (it builds the group from the command
  modules, which import the shared helpers; ``python -m nearbit.cli.main`` then has one copy);
* ``nearbit.survey.stations`` (the model) imports none of its file formats (las, witsml,
  formats): the formats import the model;
* the imports among the modules of each package form no cycle.
"""
from __future__ import annotations

import ast
from pathlib import Path

import nearbit

ROOT = Path(nearbit.__file__).resolve().parent


def _modules(package: str) -> dict:
    """{dotted name: path} of the package's modules."""
    base = ROOT.joinpath(*package.split(".")[1:])
    out = {}
    for p in sorted(base.glob("*.py")):
        out[package if p.stem == "__init__" else f"{package}.{p.stem}"] = p
    return out


def _imports(name: str, path: Path) -> set:
    """Dotted names of every module ``path`` imports (relative imports resolved; for
    ``from X import y``, both X and X.y, since y may be a submodule)."""
    pkg = name if path.stem == "__init__" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _graph(package: str) -> dict:
    mods = _modules(package)
    return {m: {i for i in _imports(m, p) if i in mods and i != m} for m, p in mods.items()}


def _cycle(graph: dict):
    """A cycle of ``graph`` as a list of modules, or None."""
    state = {}

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n, stack)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m, [])
            if found:
                return found
    return None


def test_nothing_in_the_cli_imports_main():
    offenders = [m for m, p in _modules("nearbit.cli").items() if "nearbit.cli.main" in _imports(m, p)]
    assert offenders == []


def test_the_station_model_imports_no_file_format():
    imports = _imports("nearbit.survey.stations", ROOT / "survey" / "stations.py")
    formats = {"nearbit.survey.las", "nearbit.survey.witsml", "nearbit.survey.formats"}
    assert not imports & formats, sorted(imports & formats)


def test_no_import_cycle_in_the_cli_or_the_survey_package():
    for package in ("nearbit.cli", "nearbit.survey"):
        assert _cycle(_graph(package)) is None, f"{package}: {_cycle(_graph(package))}"


def test_the_graph_reader_sees_a_cycle():
    # the check itself: a cycle is found, an acyclic graph passes
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
