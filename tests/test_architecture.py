"""The layout rules of docs/architecture.md, checked on the source: no import cycle, no module
longer than 450 lines, no backend chosen at import, ``fit`` -> ``stance_jax`` one way (the command
line, ``stance_jax.cli``, sits on top of both), the model below ``stance_jax.analysis`` and the
analysis below sweeps, sensitivity, plots and the command line."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("stance_jax", "fit")
MAX_LINES = 450


def _modules() -> dict[str, pathlib.Path]:
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


MODULES = _modules()


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(name: str, path: pathlib.Path) -> set[str]:
    """Modules of the two packages that ``name`` imports, at any depth (not under TYPE_CHECKING)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue
            if isinstance(child, ast.Import):
                found.update(alias.name for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join(anchor + ([child.module] if child.module else []))
                for alias in child.names:
                    found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base)
            visit(child)

    visit(ast.parse(path.read_text()))
    return {m for m in found if m in MODULES and m != name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _find_cycle():
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(GRAPH[node]):
            # a submodule importing its own package's __init__ is how Python resolves
            # `from . import`
            if node.startswith(nxt + "."):
                continue
            if state.get(nxt) == "open":
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(GRAPH):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_import_graph_has_no_cycle():
    assert _find_cycle() is None, f"import cycle: {' -> '.join(_find_cycle())}"


def test_the_cycle_finder_finds_a_cycle(monkeypatch):
    monkeypatch.setitem(
        GRAPH,
        "stance_jax.model.geometry",
        GRAPH["stance_jax.model.geometry"] | {"stance_jax.simulate"},
    )
    assert _find_cycle() is not None


def test_fit_is_imported_by_nothing_in_stance_jax_but_the_command_line():
    offenders = {
        m: sorted(i for i in deps if i == "fit" or i.startswith("fit."))
        for m, deps in GRAPH.items()
        if m.startswith("stance_jax") and not m.startswith("stance_jax.cli")
    }
    assert {m: d for m, d in offenders.items() if d} == {}


def _offenders(below: str, above: tuple[str, ...]) -> dict[str, list[str]]:
    """Modules of package ``below`` that import a module of one of the packages ``above``."""
    found = {
        m: sorted(i for i in deps if any(i == a or i.startswith(a + ".") for a in above))
        for m, deps in GRAPH.items()
        if m == below or m.startswith(below + ".")
    }
    return {m: d for m, d in found.items() if d}


def test_the_model_imports_nothing_that_analyses_or_integrates_it():
    above = (
        "stance_jax.analysis",
        "stance_jax.simulate",
        "stance_jax.sweep",
        "stance_jax.sensitivity",
        "stance_jax.plots",
        "stance_jax.cli",
        "fit",
    )
    assert _offenders("stance_jax.model", above) == {}


def test_the_analysis_imports_no_sweep_sensitivity_plot_or_command_line():
    above = (
        "stance_jax.sweep",
        "stance_jax.sensitivity",
        "stance_jax.plots",
        "stance_jax.cli",
        "fit",
    )
    assert _offenders("stance_jax.analysis", above) == {}


def test_the_analysis_modules_live_only_in_the_analysis_package():
    """No module is left at the analysis modules' former places."""
    names = ("linear", "closed_loop", "metrics", "sway_metrics")
    assert {f"stance_jax.{name}" for name in names} & set(MODULES) == set()
    moved = ("linear", "closed_loop", "simulation_metrics", "sway_metrics")
    assert {f"stance_jax.analysis.{name}" for name in moved} <= set(MODULES)


def _solvers_by_name(path: pathlib.Path) -> list[int]:
    """Lines of ``path`` that choose a solver by name: ``solver_settings("...")`` with a string."""
    return [
        node.lineno
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Call)
        and getattr(node.func, "id", getattr(node.func, "attr", None)) == "solver_settings"
        and any(isinstance(a, ast.Constant) and isinstance(a.value, str) for a in node.args)
    ]


def test_only_the_command_line_chooses_solvers_by_name():
    """Library code passes solver objects; names are the command line's grammar."""
    found = {
        name: _solvers_by_name(path)
        for name, path in MODULES.items()
        if not name.startswith("stance_jax.cli")
    }
    assert {name: lines for name, lines in found.items() if lines} == {}


def test_the_solver_name_finder_finds_a_name(tmp_path):
    path = tmp_path / "m.py"
    path.write_text('from x import solver_settings\nS = solver_settings("rodas5", rtol=1e-6)\n')
    assert _solvers_by_name(path) == [2]


def _defines_parse_free(path: pathlib.Path) -> bool:
    return any(
        isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == "parse_free"
        for node in ast.walk(ast.parse(path.read_text()))
    )


def test_the_free_name_grammar_lives_only_in_the_command_line():
    """The library takes free quantities as values (``Scale("stiffness")``); the grammar of their
    names (``stiffness_scale``, ``control_delay``) is the command line's: only modules of
    ``stance_jax.cli`` import ``stance_jax.cli._free_names`` or define a ``parse_free``."""
    outside = {
        name
        for name, path in MODULES.items()
        if not name.startswith("stance_jax.cli")
        and ("stance_jax.cli._free_names" in GRAPH[name] or _defines_parse_free(path))
    }
    assert outside == set()
    assert _defines_parse_free(MODULES["stance_jax.cli._free_names"])


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_is_longer_than_450_lines(name):
    assert len(MODULES[name].read_text().splitlines()) <= MAX_LINES


def test_no_library_module_chooses_a_matplotlib_backend():
    chosen = [
        name
        for name, path in MODULES.items()
        if any(
            isinstance(n, ast.Call)
            and isinstance(n.func, ast.Attribute)
            and n.func.attr == "use"
            and isinstance(n.func.value, ast.Name)
            and n.func.value.id in ("matplotlib", "mpl")
            for n in ast.walk(ast.parse(path.read_text()))
        )
    ]
    assert chosen == []


def test_the_public_api_resolves_and_imports_lazily():
    import subprocess
    import sys

    code = (
        "import sys, stance_jax as sj; assert 'equinox' not in sys.modules, 'eager import'; "
        "missing = [n for n in sj.__all__ if getattr(sj, n, None) is None]; "
        "assert not missing, missing; "
        "print(len(sj.__all__))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout) > 30


def test_every_package_is_installed():
    """A sub-package missing from pyproject's list is absent from a non-editable install (the
    notebooks, which import the installed copy, would fail)."""
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for package in PACKAGES
        for p in (ROOT / package).rglob("__init__.py")
    }
    assert found - listed == set()
