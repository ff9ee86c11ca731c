"""The package's structure: imports only run down the layers, no module reaches into another's
private names, and nothing monkey-patches the controller (tests and benchmarks wrap a backend
or subclass instead)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "pmpc_edu"

#: Layer of every module: a module may import only modules of a strictly lower layer.
#: params -> model -> discretize -> (covariance, tightening, obstacles, terminal) -> stages ->
#: subproblem / (qpsolvers ->) backends -> sqp -> controller -> simulate ->
#: (reproduce, montecarlo, bench) -> cli
LAYERS = {
    "pmpc_edu": 1,  # the package's __init__: version and public names only
    "pmpc_edu.validation": 0,
    "pmpc_edu.params": 1,
    "pmpc_edu.model": 2,
    "pmpc_edu.reference": 2,
    "pmpc_edu.tightening": 2,
    "pmpc_edu.obstacles": 2,
    "pmpc_edu.discretize": 3,
    "pmpc_edu.covariance": 4,
    "pmpc_edu.estimation": 4,
    "pmpc_edu.terminal": 5,
    "pmpc_edu.compiled": 5,  # numba versions of discretize's and covariance's hot recursions
    "pmpc_edu.scenarios": 5,
    "pmpc_edu.mpc.formulation": 5,
    "pmpc_edu.mpc.elimination": 4,  # numpy and scipy only; the fast path builds on it
    "pmpc_edu.mpc.fastpath": 5,
    "pmpc_edu.mpc.result": 5,
    "pmpc_edu.metrics": 6,
    "pmpc_edu.mpc.stages": 6,
    "pmpc_edu.mpc.qpsolvers": 6,
    "pmpc_edu.mpc.subproblem": 7,
    "pmpc_edu.mpc.backends": 7,
    "pmpc_edu.mpc.fallback": 7,
    "pmpc_edu.mpc.sqp": 8,
    "pmpc_edu.mpc": 9,
    "pmpc_edu.controller": 10,
    "pmpc_edu.nlp": 10,
    "pmpc_edu.simulate": 11,
    "pmpc_edu.plots": 11,
    "pmpc_edu.plots.explore": 12,  # built on plots.course's helpers
    "pmpc_edu.plots.animation": 12,
    "pmpc_edu.reproduce": 12,
    "pmpc_edu.animate": 13,
    "pmpc_edu.widgets": 12,
    "pmpc_edu.course": 12,
    "pmpc_edu.montecarlo": 12,
    "pmpc_edu.encounters": 12,
    "pmpc_edu.bench": 13,
    "pmpc_edu.exercises": 13,
    "pmpc_edu.site": 14,  # builds the course site; imports every module by name for the API
    "pmpc_edu.cli": 15,
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> int:
    """Layer of a module: its own entry, else its package's (plots.*, exercises.* ...)."""
    name = module
    while name not in LAYERS and "." in name:
        name = name.rsplit(".", 1)[0]
    if name not in LAYERS:
        raise KeyError(module)
    if name != module and name in ("pmpc_edu.exercises",):
        return LAYERS[name] + 1  # a lesson's grader sits above the exercises' shared helpers
    return LAYERS[name]


def _modules():
    return sorted(PKG.rglob("*.py"))


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _resolve(path: Path, node: ast.ImportFrom) -> list[tuple[str, list[str]]]:
    """(imported module, names) pairs of an import inside the package; ``from . import x``
    imports module ``x`` when x is a file or folder of that package."""
    if node.level == 0:
        if not (node.module or "").startswith("pmpc_edu"):
            return []
        base = node.module
    else:
        pkg = _module_name(path).split(".")
        if not _is_package(path):
            pkg = pkg[:-1]
        pkg = pkg[: len(pkg) - (node.level - 1)]
        base = ".".join(pkg + ([node.module] if node.module else []))
    out = []
    folder = ROOT.joinpath(*base.split("."))
    plain = []
    for alias in node.names:
        sub = folder / alias.name
        if sub.with_suffix(".py").is_file() or (sub / "__init__.py").is_file():
            out.append((f"{base}.{alias.name}", []))
        else:
            plain.append(alias.name)
    if plain:
        out.append((base, plain))
    return out


def _internal_imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            yield from ((m, names, node.lineno) for m, names in _resolve(path, node))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("pmpc_edu"):
                    yield alias.name, [], node.lineno


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_run_down_the_layers(path):
    me = _module_name(path)
    mine = _layer(me)
    for target, _, line in _internal_imports(path):
        if target == me or target.startswith(me + ".") and _is_package(path):
            continue  # a package's __init__ gathering its own modules
        if me.startswith(target + ".") and target != "pmpc_edu":
            continue  # a module importing its own package's shared helpers
        assert _layer(target) < mine, (
            f"{me} (layer {mine}) imports {target} (layer {_layer(target)}) at line {line}: "
            "imports must run down the layers"
        )


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_names_across_modules(path):
    me = _module_name(path)
    tree = ast.parse(path.read_text())
    module_aliases = set()
    for target, names, line in _internal_imports(path):
        if target == me:
            continue
        bad = [n for n in names if n.startswith("_") and not n.startswith("__")]
        assert not bad, f"{me} imports private {bad} from {target} (line {line})"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            modules = {m.rsplit(".", 1)[-1] for m, names in _resolve(path, node) if not names}
            module_aliases.update(a.asname or a.name for a in node.names if a.name in modules)
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in module_aliases and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            raise AssertionError(f"{me} uses {node.value.id}.{node.attr} (line {node.lineno})")


def _patching_sites(path: Path):
    """Assignments to ``x.step`` / ``x._solve`` and ``monkeypatch.setattr(ctrl, ...)``."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign):
            for t in node.targets:
                if isinstance(t, ast.Attribute) and t.attr in ("step", "_solve"):
                    yield node.lineno
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "setattr" and node.args
                and isinstance(node.args[0], ast.Name) and node.args[0].id == "ctrl"):
            yield node.lineno


def test_nothing_monkey_patches_the_controller():
    files = [PKG / "bench.py", *sorted((ROOT / "tests").glob("*.py")),
             *sorted((ROOT / "benchmarks").glob("*.py"))]
    sites = [(f.name, line) for f in files for line in _patching_sites(f)]
    assert not sites, f"controller patched at {sites}: wrap or replace a backend, or subclass"


def test_the_layer_table_covers_every_module():
    for path in _modules():
        _layer(_module_name(path))  # raises KeyError for a module with no layer
