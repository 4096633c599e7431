"""Imports run downwards only and close no circle (issue #31, item 4).

Every module of mhwarp/ and kernels/ (installed as mhwarp.kernels) is read with ``ast``, not
imported: its imports at module level and inside functions are mapped to the modules they
name. The tests fail on (a) a module the layer table does not place, (b) an import circle
between modules, (c) an import of a higher layer, (d) a name imported from a module that
does not define it, (e) an import inside a function without a reason.

An import ``from .a import b`` is an edge to the module ``a.b`` where that is a module, else
to ``a`` (a package's ``__init__`` where ``a`` is a package). The parent packages that
Python runs on the way (``mhwarp/__init__.py`` for every import) are not edges: the
package root is the top face, and its re-exports are what it imports.
"""

import ast
import fnmatch
import io
import tokenize
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = (("mhwarp", ROOT / "mhwarp"), ("mhwarp.kernels", ROOT / "kernels"))

# The layers, from the top (docs/architecture.md, "Imports"). A module may import from its
# own layer (without a circle) and from every layer below it. A module belongs to the first
# layer with a pattern that names it ("pkg.*": every module inside pkg).
LAYERS = (
    ("faces", ("mhwarp", "mhwarp.__main__", "mhwarp.cli", "mhwarp.campaign", "mhwarp.campaign_summary", "mhwarp.view",
               "mhwarp.paraview",
               "mhwarp.pvpython", "mhwarp.picture")),      # the package's API, command line, campaign, views
    ("biaxial", ("mhwarp.biaxial", "mhwarp.biaxial.*")),   # the paper's test, an application of the engine
    ("simulation", ("mhwarp.simulation", "mhwarp.arguments", "mhwarp.batch")),  # the facades that wire the engine
    # and the outputs; the checks of a Simulation's arguments
    ("io", ("mhwarp.io", "mhwarp.io.*")),                  # files, results, VTK, checkpoints, writers, triggers
    ("engine", ("mhwarp.engine", "mhwarp.engine.*")),      # Model, State, Control, Solver, observers, step
    ("scene", ("mhwarp.scene",)),                          # the host-side scene (holds a ContactLaw)
    ("physics", ("mhwarp.physics", "mhwarp.physics.*")),   # contact laws, bonds, hydrate (host side)
    ("kernels", ("mhwarp.kernels", "mhwarp.kernels.*")),   # Warp only
    ("leaves", ("mhwarp.errors", "mhwarp.version", "mhwarp.progress", "mhwarp.geometry",
                "mhwarp.plotting")),                       # import nothing of mhwarp
)

# An import inside a function needs a reason: it is of a module that is optional or slow to
# import (seconds of `import mhwarp` otherwise, for a file format or a plot few runs make)
# and its line says why in a comment. Everything else is imported at the top of its module.
LAZY = {"h5py", "pyvista", "matplotlib", "distributed", "dask", "fcntl"}

def module_files():
    """{module name: (path, is a package)} of every module of mhwarp and its kernels."""
    found = {}
    for package, folder in SOURCES:
        for path in sorted(folder.rglob("*.py")):
            parts = [package, *path.relative_to(folder).with_suffix("").parts]
            is_package = parts[-1] == "__init__"
            found[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return found


MODULES = module_files()


@lru_cache(maxsize=None)
def parsed(name):
    path = MODULES[name][0]
    return ast.parse(path.read_text(), filename=str(path))


def inside_function(tree):
    """The ids of the import nodes that lie inside a function (or lambda)."""
    inside = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            inside.update(id(n) for n in ast.walk(node) if isinstance(n, (ast.Import, ast.ImportFrom)))
    return inside


def imports(name):
    """(target, names, node, in a function) of every import of module ``name``: ``target``
    the module it names (a module of mhwarp, or the top-level name of another package),
    ``names`` the names a from-import takes from a mhwarp module (else ())."""
    tree = parsed(name)
    lazy = inside_function(tree)
    package = name if MODULES[name][1] else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = alias.name
                if target.split(".")[0] == "mhwarp":
                    while target not in MODULES:
                        target = target.rpartition(".")[0]
                else:
                    target = target.split(".")[0]
                found.append((target, (), node, id(node) in lazy))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module
            if base.split(".")[0] != "mhwarp":
                found.append((base.split(".")[0], (), node, id(node) in lazy))
                continue
            taken = []
            for alias in node.names:
                if f"{base}.{alias.name}" in MODULES:
                    found.append((f"{base}.{alias.name}", (), node, id(node) in lazy))
                else:
                    taken.append(alias.name)
            if taken:
                found.append((base, tuple(taken), node, id(node) in lazy))
    return found


def layer_of(name):
    for index, (_, patterns) in enumerate(LAYERS):
        if any(fnmatch.fnmatchcase(name, pattern) for pattern in patterns):
            return index
    return None


def where(name, node):
    return f"{MODULES[name][0].relative_to(ROOT)}:{node.lineno}"


def graph():
    """{module: {imported module of mhwarp: first place}}."""
    edges = {}
    for name in MODULES:
        edges[name] = {}
        for target, _, node, _ in imports(name):
            if target in MODULES and target != name:
                edges[name].setdefault(target, where(name, node))
    return edges


def circles(edges):
    """The strongly connected components of more than one module (Tarjan), sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


def top_level_names(tree):
    """The names a module binds at its top level (also inside module-level if/try/with)."""
    names = set()

    def bind(target):
        if isinstance(target, ast.Name):
            names.add(target.id)
        elif isinstance(target, (ast.Tuple, ast.List)):
            for element in target.elts:
                bind(element)
        elif isinstance(target, ast.Starred):
            bind(target.value)

    def scan(body):
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, ast.Assign):
                for target in node.targets:
                    bind(target)
            elif isinstance(node, (ast.AnnAssign, ast.AugAssign)):
                bind(node.target)
            elif isinstance(node, ast.Import):
                names.update((a.asname or a.name).split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                names.update(a.asname or a.name for a in node.names)
            elif isinstance(node, ast.If):
                scan(node.body)
                scan(node.orelse)
            elif isinstance(node, ast.Try):
                scan(node.body)
                scan(node.orelse)
                scan(node.finalbody)
                for handler in node.handlers:
                    scan(handler.body)
            elif isinstance(node, ast.With):
                scan(node.body)
    scan(tree.body)
    return names


def comments(name):
    """{line: comment text} of module ``name``."""
    text = MODULES[name][0].read_text()
    return {token.start[0]: token.string for token in tokenize.generate_tokens(io.StringIO(text).readline)
            if token.type == tokenize.COMMENT}


def test_the_layer_table_places_every_module():
    assert len(MODULES) > 40 and "mhwarp.kernels.forces" in MODULES and "mhwarp.view" in MODULES
    unplaced = sorted(name for name in MODULES if layer_of(name) is None)
    assert not unplaced, f"add these modules to LAYERS (tests/test_layers.py, docs/architecture.md): {unplaced}"


def test_no_import_circle():
    found = circles(graph())
    edges = graph()
    lines = []
    for component in found:
        inside = set(component)
        lines.append(" <-> ".join(component) + ": " + ", ".join(
            f"{a} -> {b} ({place})" for a in component for b, place in sorted(edges[a].items()) if b in inside))
    assert not found, "import circles:\n" + "\n".join(lines)


def test_imports_run_downwards():
    upward = []
    for name, targets in graph().items():
        for target, place in sorted(targets.items()):
            if layer_of(target) is not None and layer_of(name) is not None and layer_of(target) < layer_of(name):
                upward.append(f"{place}: {name} ({LAYERS[layer_of(name)][0]}) imports {target} "
                              f"({LAYERS[layer_of(target)][0]}, above it)")
    assert not upward, "imports that go up the layers:\n" + "\n".join(upward)


def test_imported_names_exist():
    """What a module imports from another module of mhwarp, that module defines (or
    imports) at its top level: a name moved away fails here, not at the first call."""
    missing = []
    for name in MODULES:
        for target, taken, node, _ in imports(name):
            if taken and target in MODULES:
                defined = top_level_names(parsed(target))
                missing += [f"{where(name, node)}: {target} has no {t}" for t in taken
                            if t not in defined and t != "*"]
    assert not missing, "\n".join(missing)


def test_imports_inside_functions_have_a_reason():
    unexplained = []
    for name in MODULES:
        notes = None
        for target, _, node, lazy in imports(name):
            if not lazy:
                continue
            if notes is None:
                notes = comments(name)
            said = [notes[line] for line in range(node.lineno, node.end_lineno + 1) if line in notes]
            reason = any(not note.lstrip("# ").startswith("noqa") or "(" in note for note in said)
            if target not in LAZY or not reason:
                unexplained.append(f"{where(name, node)}: {ast.unparse(node)}"
                                   + ("" if target in LAZY else " (import it at the top of the module)"))
    assert not unexplained, "imports inside functions without a reason:\n" + "\n".join(unexplained)
