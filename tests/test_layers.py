"""Imports point down: no cycle between twin's modules, no edge up the declared layer order.

Every ``import`` and ``from ... import`` in every module under twin/ counts, at any depth
(function bodies and ``TYPE_CHECKING`` blocks included): a late import that closes a cycle still
closes it. ``from twin.a import b`` is an edge to the module ``twin.a.b`` when there is one, else
to ``twin.a``. A package's ``__init__`` is a module of its own (``twin.radio``); importing a
submodule is not counted as importing its parent package. Imports by name
(``importlib.import_module("twin.cli.core")``, the command and benchmark tables) are not edges.
"""

from __future__ import annotations

import ast
from pathlib import Path

import twin

ROOT = Path(twin.__file__).resolve().parent

# Lowest first. A module belongs to the layer of the longest prefix that names it; an import may
# go to its own layer or any layer below, never above. Within a layer only cycles are forbidden.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("twin.errors", "twin.version", "twin.jit", "twin.geometry", "twin.child", "twin.tomlfile", "twin.atomic"),
    # the error type, the version, the numba switch, plain geometry (the weighted k-means), child processes,
    # bounded TOML reading, atomic writes
    ("twin.sumo_tools",),  # finding and running SUMO's binaries and tools
    ("twin.config",),  # scenario files: typed, validated sections
    ("twin.city", "twin.osm"),  # network geometry, buildings, mesh; OSM extracts, their networks and buildings
    ("twin.traffic",),  # demand, the libsumo adapter, the TrajectoryStore
    ("twin.radio",),  # LoS engines, channel, association
    ("twin.scenario", "twin.osm.importer"),  # bundles: city + traffic + LoS; importing an OSM extract as one
    ("twin.coverage",),  # coverage verification: regions, proposals, estimators, the predictor
    ("twin.planning",),  # the env, rewards, learners, baselines, training
    ("twin.experiments",),  # experiments of planning runs: the paper's grid, the ladder, the TorchRL reference
    ("twin.viz",),  # sinks: the recorder and the viewer
    ("twin.bench",),  # the benchmarks behind the docs' figures
    ("twin.cli",),  # the command line
    ("twin",),  # the package root: the public facade (load_scenario)
)

# Edges allowed to break the rules, each with its reason: (importer, imported) -> why. Empty: every
# import points down and no two modules import each other. An entry that no longer exists fails.
ALLOWED: dict[tuple[str, str], str] = {
}


def modules() -> dict[str, Path]:
    """Module name -> file, for every module under twin/."""
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The twin modules that module ``name`` (file ``path``) imports, anywhere in its body."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                head = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(head + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def layer(name: str) -> int:
    """The rank of ``name``'s layer (the longest matching prefix); -1 when no layer names it."""
    best, rank = -1, -1
    for k, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and len(p) > best:
                best, rank = len(p), k
    return rank


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_every_module_has_a_layer() -> None:
    missing = [name for name in modules() if layer(name) < 0]
    assert not missing, f"modules in no layer (add them to LAYERS): {missing}"


def test_no_import_cycles() -> None:
    edges = {a: {b for b in bs if (a, b) not in ALLOWED} for a, bs in graph().items()}
    found = cycles(edges)
    detail = "; ".join(" <-> ".join(c) + " (" + ", ".join(f"{a} -> {b}" for a in c for b in sorted(edges[a])
                                                       if b in c) + ")" for c in found)
    assert not found, f"import cycles: {detail}"


def test_no_upward_imports() -> None:
    up = sorted((a, b) for a, bs in graph().items() for b in bs
                if layer(b) > layer(a) and (a, b) not in ALLOWED)
    assert not up, "imports up the layer order: " + ", ".join(
        f"{a} ({LAYERS[layer(a)][0]}) -> {b} ({LAYERS[layer(b)][0]})" for a, b in up)


def test_allowed_edges_still_exist() -> None:
    g = graph()
    gone = [edge for edge in ALLOWED if edge[1] not in g.get(edge[0], set())]
    assert not gone, f"allowed edges that no longer exist (remove them from ALLOWED): {gone}"


def test_domain_packages_do_not_import_the_cli() -> None:
    """Only the command line (and the planning command group, allowed above) imports twin.cli."""
    bad = sorted((a, b) for a, bs in graph().items() for b in bs
                 if b.startswith("twin.cli") and not a.startswith("twin.cli") and (a, b) not in ALLOWED)
    assert not bad, f"imports of the CLI from library code: {bad}"


def test_the_checker_sees_late_imports_and_cycles(tmp_path: Path) -> None:
    """The parser counts function-level and relative imports, and the cycle finder finds them."""
    pkg = tmp_path / "twin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from twin.b import g\n    return g\n")
    (pkg / "b.py").write_text("from . import a\n\ndef g():\n    return a\n")
    known = {"twin": pkg / "__init__.py", "twin.a": pkg / "a.py", "twin.b": pkg / "b.py"}
    edges = {n: imports(n, p, known) for n, p in known.items()}
    assert edges == {"twin": set(), "twin.a": {"twin.b"}, "twin.b": {"twin.a"}}
    assert cycles(edges) == [["twin.a", "twin.b"]]
    assert layer("twin.radio.los") > layer("twin.city.model") > layer("twin.config") and layer("twin") == len(LAYERS) - 1
