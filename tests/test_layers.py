"""The package's layers, read from the source with ``ast`` (nothing is imported).

Every module may import its own package and the layers below it, never a layer above nor
another package of its own layer; no two modules import each other, directly or round a
loop; imports sit at the top of the module, except a few heavy third-party libraries that
only some functions need (``LAZY``, each with its measured start-up cost).
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: Bottom -> top; a module imports its own package and lower layers only.
LAYERS = (
    ("anatomy",), ("geometry",), ("io",), ("workflow",), ("segmentation", "meshing"),
    ("personalisation",), ("radiography",), ("fe",), ("spine",), ("views",), ("stages",),
)

#: Third-party modules a function may import (lazily), with what each adds to a job's start-up in ms:
#: the cumulative ``python -X importtime`` of ``import X`` (best of 5) after ``import numpy,
#: vtkmodules.vtkCommonCore, vtkmodules.vtkCommonDataModel, vtkmodules.util.numpy_support`` (what every
#: job loads anyway, through ``geometry.mesh``), on the 2-core development machine.  Listed: 50 ms or
#: more.  Not listed, so imported at the top: once VTK's core is loaded vtkIOXML 9, vtkFiltersCore 16,
#: vtkFiltersModeling 40, vtkFiltersSources 11, vtkIOImage 17; skimage.measure 2 (a lazy loader),
#: fast_simplification 19, tetgen 30, pytetwild 32, triangle 2, concurrent.futures' ProcessPoolExecutor 51.
#: A listed library stays lazy only where its module is loaded by jobs that never call the function
#: needing it: ``io.files``, ``io.vtu``, ``io.points_table`` (every job, the Snakefile and the radiograph
#: jobs, which load no VTK otherwise), ``fe.material`` (HU sampling, only
#: ``fe_standard``), ``fe.export`` / ``fe.abaqus_text`` (``spine.discs`` loads them for ``FEPart``),
#: ``segmentation.separation`` / ``quality`` / ``metrics`` (the package's ``__init__`` loads them for
#: every user of ``segmentation``), the pictures (``views.render``, ``views.strain``,
#: ``personalisation.error_map``), ``geometry.mesh`` (pymeshlab, for one check).
LAZY = {
    "vtkmodules.vtkCommonCore": 162,             # with vtkCommonDataModel, util, vtkIOXML, after numpy alone
    "vtkmodules.vtkCommonDataModel": 162,
    "vtkmodules.util": 162,
    "vtkmodules.vtkIOXML": 162,
    "SimpleITK": 94,
    "pandas": 350,
    "meshio": 112,
    "pymeshlab": 110,
    "matplotlib": 607,                           # matplotlib.figure; backend_agg 356
    "mpl_toolkits": 568,                         # mpl_toolkits.mplot3d
    "scipy.ndimage": 339,
    "scipy.signal": 1502,
    "scipy.special": 352,
    "scipy.sparse": 475,                         # scipy.sparse.csgraph
    "scipy.spatial": 549,                        # cKDTree
    "skimage.morphology": 409,
    "skimage.segmentation": 627,                 # random_walker, loaded on first use (lazy loader)
    "vtkmodules.vtkRenderingCore": 96,           # with OpenGL2, FreeType and Annotation, always together
    "vtkmodules.vtkRenderingOpenGL2": 83,
    "vtkmodules.vtkRenderingFreeType": 35,       # only ever imported with vtkRenderingCore
    "vtkmodules.vtkRenderingAnnotation": 41,     # only ever imported with vtkRenderingCore
}



@dataclass(frozen=True)
class Import:
    module: str      # the importing module
    target: str      # the imported module (internal: resolved to a module of the package)
    line: int
    in_function: bool

    def __str__(self):
        return f"{self.module} (line {self.line}) imports {self.target}"


def module_names(root: Path, package: str) -> dict:
    """``{dotted module name: (path, is_package)}`` of every module under ``root / package``."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return out


def _resolve(name, modules):
    """The longest prefix of ``name`` that is a module of the package (``None``: not internal)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in modules:
            return ".".join(parts[:end])
    return None


def _targets(node, module, is_package, modules, package):
    """The modules one ``import`` statement loads (internal ones resolved to a module)."""
    if isinstance(node, ast.Import):
        return [_resolve(a.name, modules) or a.name for a in node.names]
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[:len(base) - node.level + 1]
        source = ".".join(base + ([node.module] if node.module else []))
    else:
        source = node.module
    if source != package and not source.startswith(package + "."):
        return [f"{source}.{a.name}" for a in node.names]   # ``from scipy import ndimage``: scipy.ndimage
    return [_resolve(f"{source}.{a.name}", modules) or _resolve(source, modules) or source for a in node.names]


def read_imports(root: Path, package: str) -> list:
    """Every import of every module under ``root / package``, at any depth."""
    modules = module_names(root, package)
    found = []
    for module, (path, is_package) in modules.items():
        def visit(node, in_function):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    found.extend(Import(module, t, child.lineno, in_function)
                                 for t in _targets(child, module, is_package, modules, package))
                visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))
        visit(ast.parse(path.read_text(), str(path)), False)
    return found


def _internal(imports, package):
    return [i for i in imports if i.target == package or i.target.startswith(package + ".")]


def import_graph(imports, package) -> dict:
    """``{module: {module it loads}}``: the imported module and the packages above it whose
    ``__init__`` runs first (not the importer's own, already running when it is imported)."""
    graph = {}
    for imp in imports:
        graph.setdefault(imp.module, set())
    for imp in _internal(imports, package):
        parts = imp.target.split(".")
        for end in range(2, len(parts) + 1):
            parent = ".".join(parts[:end])
            if parent in graph and parent != imp.module and not imp.module.startswith(parent + "."):
                graph[imp.module].add(parent)
    return graph


def cycles(graph) -> list:
    """The strongly connected components of more than one module, or a module importing itself."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def connect(v):   # Tarjan; the package is small enough for recursion
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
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
            if len(component) > 1 or v in graph.get(v, ()):
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def _layer(module, package):
    """(rank, subpackage) of a module; ``None`` rank for a subpackage in no layer."""
    sub = module.split(".")[1] if "." in module else ""
    return next((rank for rank, layer in enumerate(LAYERS) if sub in layer), None), sub


def layer_violations(imports, package) -> list:
    """One message per import of a higher layer, of another package of the same layer, or by or
    of a module in no layer."""
    bad = []
    for imp in _internal(imports, package):
        (rank, sub), (target_rank, target_sub) = _layer(imp.module, package), _layer(imp.target, package)
        if rank is None or target_rank is None:
            bad.append(f"{imp}: {sub if rank is None else target_sub or package!r} is in no layer of LAYERS")
        elif target_rank > rank or (target_rank == rank and target_sub != sub):
            bad.append(f"{imp}: layer {target_sub} is not below {sub}")
    return bad


def lazy_violations(imports, package, lazy=LAZY) -> list:
    """One message per import inside a function, unless of a ``lazy`` third-party module."""
    bad, seen = [], set()
    for imp in imports:
        if not imp.in_function or (imp.module, imp.line) in seen:
            continue
        seen.add((imp.module, imp.line))   # one message per statement
        if imp.target == package or imp.target.startswith(package + "."):
            bad.append(f"{imp} inside a function: internal imports go at the top of the module")
        elif not any(imp.target == name or imp.target.startswith(name + ".") for name in lazy):
            bad.append(f"{imp} inside a function: not a measured-heavy module of LAZY, import it at the top")
    return bad


@pytest.fixture(scope="module")
def imports():
    return read_imports(SRC, "vertebraflow")


def test_no_import_cycle(imports):
    found = cycles(import_graph(imports, "vertebraflow"))
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_every_import_goes_down_the_layers(imports):
    bad = layer_violations(imports, "vertebraflow")
    assert not bad, "\n".join(bad)


def test_imports_are_at_the_top_unless_measured_heavy(imports):
    bad = lazy_violations(imports, "vertebraflow")
    assert not bad, "\n".join(bad)


def _write(root, files):
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_checks_find_a_cycle_an_upward_import_and_a_lazy_one(tmp_path):
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/anatomy.py": "import re\n",
        "pkg/io/__init__.py": "from .a import x\n",
        "pkg/io/a.py": "from pkg.io import b\nx = 1\n",
        "pkg/io/b.py": "from . import a\n",                              # cycle a <-> b
        "pkg/geometry/__init__.py": "",
        "pkg/geometry/m.py": "def f():\n    from ..stages.s import y\n",  # upward and lazy
        "pkg/stages/__init__.py": "",
        "pkg/stages/s.py": "import pkg.anatomy\ny = 2\ndef g():\n    import SimpleITK\n    import csv\n",
        "pkg/meshing/__init__.py": "",
        "pkg/meshing/k.py": "from pkg.segmentation import t\n",          # same layer
        "pkg/segmentation/__init__.py": "",
        "pkg/segmentation/t.py": "",
        "pkg/extra/__init__.py": "import pkg.io\n",                      # in no layer
    })
    found = read_imports(tmp_path, "pkg")
    assert cycles(import_graph(found, "pkg")) == [["pkg.io.a", "pkg.io.b"]]
    layers = layer_violations(found, "pkg")
    assert layers == [
        "pkg.extra (line 1) imports pkg.io: 'extra' is in no layer of LAYERS",
        "pkg.geometry.m (line 2) imports pkg.stages.s: layer stages is not below geometry",
        "pkg.meshing.k (line 1) imports pkg.segmentation.t: layer segmentation is not below meshing",
    ], layers
    lazy = lazy_violations(found, "pkg")
    assert lazy == [
        "pkg.geometry.m (line 2) imports pkg.stages.s inside a function: internal imports go at the top of "
        "the module",
        "pkg.stages.s (line 5) imports csv inside a function: not a measured-heavy module of LAZY, import it "
        "at the top",
    ], lazy
