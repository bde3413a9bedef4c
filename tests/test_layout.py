"""The package's layout, read from its source with the standard library's ``ast``.

- no import cycles between dspolicy's modules;
- a lower layer never imports a higher one (the table of ``dspolicy/__init__.py``),
  and the robot does not import the high level;
- imports sit at the top of a file, except the heavy optional ones (MuJoCo,
  matplotlib, pycma) and the few the list below names with their reason;
- no file is much longer than 600 lines and no class much longer than 300;
- the code cites ``docs/method.md``, never a file outside the repository;
- the package map of ``dspolicy/__init__.py`` names every subpackage.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "dspolicy"

#: the layers, lowest first; a module may import its own layer's package and lower layers only
LAYERS = [
    {"exceptions", "_version", "_jobs", "_pinning"},
    {"_io", "_jax", "limits", "_engine"},
    {"data", "_rundir"},
    {"learn", "optim"},
    {"evaluate", "scenes"},
    {"improve", "robot"},
    {"plotting"},
    {"_cliutil"},
    {"_sweep"},
    {"_demo", "_suite", "_export"},
    {"cli"},
    {"__main__"},
]
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}

#: imports allowed inside functions: module -> {imported module: why}
DEFERRED = {
    "dspolicy.cli": {"dspolicy.plotting": "matplotlib", "dspolicy.robot": "MuJoCo",
                     "dspolicy.robot.render": "MuJoCo"},
    "dspolicy.optim.cmaes": {"cma": "pycma imports matplotlib"},
    "dspolicy.learn.estimator": {"sklearn.utils": "only scikit-learn calls __sklearn_tags__; not a dependency"},
    "dspolicy.data.demonstrations": {"scipy.signal": "1 s to import, for smooth() only"},
    "dspolicy._cliutil": {"dspolicy.plotting": "matplotlib", "dspolicy.robot": "MuJoCo"},
    "dspolicy._suite": {"dspolicy.plotting": "matplotlib"},
    "dspolicy._sweep": {"dspolicy.plotting": "matplotlib"},
    "dspolicy._jobs": {"distributed": "the cluster extra, in a Dask worker only",
                       "distributed.worker": "the cluster extra, in a Dask worker only"},
    "dspolicy._engine": {"dask": "the cluster extra: only --jobs N > 1 and --scheduler need it",
                         "dask.distributed": "the cluster extra", "distributed.scheduler": "the cluster extra",
                         "distributed.utils": "the cluster extra"},
    "dspolicy._demo": {"dspolicy.plotting": "matplotlib", "dspolicy.robot": "MuJoCo",
                       "dspolicy.robot.render": "MuJoCo"},
}

MAX_FILE_LINES = 600
MAX_CLASS_LINES = 320


def _modules():
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(module, node):
    """The dspolicy modules an import node names (relative imports resolved)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = module.split(".")
    is_pkg = MODULES[module].name == "__init__.py"
    if node.level:
        base = base[: len(base) - node.level + (1 if is_pkg else 0)]
        prefix = ".".join(base + ([node.module] if node.module else []))
    else:
        prefix = node.module or ""
    names = []
    for a in node.names:
        full = f"{prefix}.{a.name}"
        names.append(full if full in MODULES else prefix)
    return names


def _imports():
    """module -> list of (imported module, line, at top level)."""
    out = {}
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        found = []

        def visit(node, in_function):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    found.extend((name, child.lineno, not in_function) for name in _resolve(module, child))
                visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)))

        visit(tree, False)
        out[module] = found
    return out


IMPORTS = _imports()


def _internal(name):
    return name == "dspolicy" or name.startswith("dspolicy.")


def _layer(module):
    parts = module.split(".")
    return LAYER.get(parts[1]) if len(parts) > 1 else None


def test_every_module_is_in_a_layer():
    missing = sorted({m.split(".")[1] for m in MODULES if m != "dspolicy" and _layer(m) is None})
    assert not missing, f"modules outside the layer table: {missing}"


def test_no_import_cycles():
    graph = {m: {n for n, _, _ in IMPORTS[m] if n in MODULES and n != m} for m in MODULES}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_lower_layers_never_import_higher_ones():
    bad = []
    for m, found in IMPORTS.items():
        lm = _layer(m)
        if lm is None:
            continue
        own = m.split(".")[1]
        for n, line, _ in found:
            if n == "dspolicy":
                bad.append(f"{m}:{line} imports the top-level dspolicy (import the subpackage itself)")
                continue
            if not _internal(n):
                continue
            other = n.split(".")[1]
            if other == own:
                continue
            ln = LAYER[other]
            if ln >= lm:
                bad.append(f"{m}:{line} imports {n} (layer {ln} >= {lm})")
    assert not bad, "\n".join(bad)


def test_the_robot_does_not_import_the_high_level():
    bad = [f"{m}:{line} imports {n}" for m, found in IMPORTS.items() if m.startswith("dspolicy.robot")
           for n, line, _ in found if n.startswith("dspolicy.improve") or n.startswith("dspolicy.plotting")]
    assert not bad, bad


def test_imports_are_at_the_top_of_the_file():
    bad = []
    for m, found in IMPORTS.items():
        allowed = DEFERRED.get(m, {})
        for n, line, top in found:
            if top or n in allowed:
                continue
            bad.append(f"{m}:{line} imports {n} inside a function")
    assert not bad, "\n".join(bad)


def test_the_deferred_imports_listed_are_still_deferred():
    # the allow-list must not go stale: each entry names an import that exists, inside a function
    for m, allowed in DEFERRED.items():
        deferred = {n for n, _, top in IMPORTS[m] if not top}
        assert set(allowed) <= deferred, (m, set(allowed) - deferred)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_files_are_short(module):
    n = len(MODULES[module].read_text(encoding="utf-8").splitlines())
    assert n <= MAX_FILE_LINES, f"{MODULES[module].relative_to(ROOT)} has {n} lines"


def test_classes_are_short():
    long = []
    for m, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
                long.append(f"{m}.{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert not long, long


def test_the_code_cites_only_files_of_the_repository():
    bad = []
    for path in list(PKG.rglob("*.py")) + list((ROOT / "benchmarks").glob("*.py")):
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if "NOTES.md" in line or "paper.md" in line or "shared/" in line:
                bad.append(f"{path.relative_to(ROOT)}:{i}")
    assert not bad, bad


def test_method_doc_sections_cited_by_the_code_exist():
    doc = (ROOT / "docs" / "method.md").read_text(encoding="utf-8")
    sections = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)[. ]", doc, flags=re.M))
    cited = set()
    for path in PKG.rglob("*.py"):
        text = path.read_text(encoding="utf-8").replace("\n", " ")
        for m in re.finditer(r"docs/method\.md,?\s+sections?\s+([\d.,\sand-]+)", text):
            cited |= set(re.findall(r"\d+(?:\.\d+)?", m.group(1)))
    cited = {c.rstrip(".") for c in cited}
    assert cited, "no docstring cites docs/method.md"
    assert cited <= sections, f"cited but missing in docs/method.md: {sorted(cited - sections)}"


def test_package_map_names_every_subpackage():
    doc = ast.get_docstring(ast.parse((PKG / "__init__.py").read_text(encoding="utf-8")))
    top = {p.name for p in PKG.iterdir() if (p.is_dir() and (p / "__init__.py").exists())}
    top |= {p.stem for p in PKG.glob("*.py") if p.stem != "__init__"}
    missing = sorted(name for name in top if f"``dspolicy.{name}``" not in doc)
    assert not missing, f"the package map of dspolicy/__init__.py misses {missing}"


def _doc_texts():
    return {p: p.read_text(encoding="utf-8") for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]}


def test_docs_name_files_that_exist():
    bad = []
    for path, text in _doc_texts().items():
        for m in re.finditer(r"(?:dspolicy|benchmarks|examples|docs|tests)/[\w./-]*\w", text):
            if not (ROOT / m.group(0)).exists():
                bad.append(f"{path.name}: {m.group(0)}")
    assert not bad, bad


def test_docs_name_modules_and_objects_that_exist():
    import importlib

    bad = []
    for path, text in _doc_texts().items():
        for m in re.finditer(r"\bdspolicy(?:\.[A-Za-z_]\w*)+", text):
            parts = m.group(0).split(".")
            k = max(i for i in range(1, len(parts) + 1) if ".".join(parts[:i]) in MODULES)
            obj = importlib.import_module(".".join(parts[:k]))
            try:
                for attr in parts[k:]:
                    obj = getattr(obj, attr)
            except AttributeError:
                bad.append(f"{path.name}: {m.group(0)}")
    assert not bad, bad


#: the modules that may open files for writing: the atomic writer, and the run folder's lock file
WRITERS = {"dspolicy._io", "dspolicy._rundir"}


def test_every_file_is_written_through_the_atomic_writer():
    # open(..., "w"/"a"/"x"), os.open, and savefig / np.save* / Image.save given a path write a file outside
    # dspolicy._io.atomic_write; they may only write to buffers (io.BytesIO) that atomic_write then stores
    bad = []
    for m, path in MODULES.items():
        if m in WRITERS:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else (f.id if isinstance(f, ast.Name) else "")
            if name == "open" and isinstance(f, ast.Attribute) and getattr(f.value, "id", "") == "os":
                bad.append(f"{m}:{node.lineno} os.open")
            elif name == "open":
                modes = [a for a in node.args[1:2]] + [k.value for k in node.keywords if k.arg == "mode"]
                if any(isinstance(a, ast.Constant) and set(str(a.value)) & set("wax+") for a in modes):
                    bad.append(f"{m}:{node.lineno} open(..., {ast.unparse(modes[0])})")
            elif name in ("savefig", "save", "savez", "savez_compressed", "savetxt", "to_csv") and node.args:
                target = node.args[0]
                if not (isinstance(target, ast.Name) and target.id in ("buf", "fh")):
                    if name == "save" and isinstance(f, ast.Attribute) and getattr(f.value, "id", "") != "np":
                        continue  # model.save(path): our own method, which goes through atomic_write
                    bad.append(f"{m}:{node.lineno} {name}({ast.unparse(target)})")
    assert not bad, "\n".join(bad)
