"""The architecture as rules on the import graph, read statically (``ast``) from the source tree.

Every import counts, at module level or inside a function, except those under ``if TYPE_CHECKING:``
(type-only, never run). The numerical core is ``wavediff.models``; the contract is ``wavediff.client``'s
``contract``/``errors``/``formats``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# repository folder -> installed package (pyproject's package-dir)
PACKAGES = {"wavediff": "wavediff", "models": "wavediff.models", "server": "wavediff.server",
            "worker": "wavediff.worker", "client": "wavediff.client"}
BARE = {"models", "server", "worker", "client"}
HEAVY = {"torch", "numpy", "scipy", "trimesh", "skimage", "pywt", "numba", "onnxruntime", "onnx", "safetensors",
         "igl", "ot", "PIL"}
HTTP = {"fastapi", "starlette", "uvicorn", "httpx"}


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([PACKAGES[parts[0]], *parts[1:]])


def source_files() -> dict[str, Path]:
    files = {}
    for folder in PACKAGES:
        for path in sorted((REPO / folder).rglob("*.py")):
            files[module_name(path)] = path
    return files


FILES = source_files()


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node except the bodies of ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                stack.extend(child.orelse)
            else:
                stack.append(child)


def imports_of(module: str, path: Path) -> set[str]:
    """Dotted names a module imports; ``from pkg import sub`` names ``pkg.sub`` when that is a module."""
    out: set[str] = set()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.add(sub if sub in FILES else base)
    return out


GRAPH = {m: imports_of(m, p) for m, p in FILES.items()}


def ours(name: str) -> bool:
    return name == "wavediff" or name.startswith("wavediff.")


def third_party(names: set[str]) -> set[str]:
    tops = {n.split(".")[0] for n in names if not ours(n)}
    return {t for t in tops if t not in sys.stdlib_module_names and t != "__future__"}


def closure(start: str) -> set[str]:
    """Our modules reachable from ``start`` (including it)."""
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m in seen or m not in GRAPH:
            continue
        seen.add(m)
        todo.extend(n for n in GRAPH[m] if ours(n))
    return seen


def in_package(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_the_graph_is_read() -> None:
    """Guards the rules below against passing on an empty or misread tree."""
    assert "wavediff.server.app" in GRAPH and "wavediff.models.inference.pipeline" in GRAPH
    assert "wavediff.models.diffusion.samplers" in GRAPH["wavediff.models.inference.pipeline"]
    assert "fastapi" in third_party(GRAPH["wavediff.server.app"])


def _project_sources() -> list[Path]:
    """The project's own Python files: tracked or not yet added, never what .gitignore keeps out (the venv,
    build/ with container storage, node_modules)."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "*.py"],
                             cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (an unpacked sdist)
        return sorted(p for p in REPO.rglob("*.py") if not {".venv", "build", "node_modules"} & set(p.parts))
    return sorted(REPO / line for line in out.splitlines() if (REPO / line).is_file())


@pytest.mark.parametrize("path", _project_sources(),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_nothing_imports_a_bare_top_level_name(path: Path) -> None:
    """The installed names are ``wavediff.*``: a bare ``models``/``client`` import works only by accident."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
        bare = [n for n in names if n.split(".")[0] in BARE]
        assert not bare, f"{path.relative_to(REPO)}:{node.lineno} imports {bare}: use wavediff.{bare[0]}"


def test_the_api_never_reaches_torch_or_the_numerical_core() -> None:
    for module in (m for m in GRAPH if in_package(m, "wavediff.server")):
        reach = closure(module)
        core = sorted(m for m in reach if in_package(m, "wavediff.models"))
        assert not core, f"{module} reaches the numerical core: {core}"
        workers = sorted(m for m in reach if in_package(m, "wavediff.worker") and m != "wavediff.worker.protocol"
                         and m != "wavediff.worker")
        assert not workers, f"{module} reaches the worker beyond its protocol: {workers}"
        heavy = third_party(set().union(*(GRAPH[m] for m in reach))) & HEAVY
        assert not heavy, f"{module} imports {sorted(heavy)}"


def test_the_numerical_core_never_imports_the_service() -> None:
    for module in (m for m in GRAPH if in_package(m, "wavediff.models")):
        ours_ = [n for n in GRAPH[module] if ours(n)]
        bad = [n for n in ours_ if not (in_package(n, "wavediff.models") or in_package(n, "wavediff.client"))]
        assert not bad, f"{module} imports {bad}"
        service = third_party(GRAPH[module]) & {"fastapi", "starlette", "uvicorn", "redis", "httpx"}
        assert not service, f"{module} imports {sorted(service)}"


def test_the_client_imports_nothing_else_of_ours_nor_torch_nor_fastapi() -> None:
    for module in (m for m in GRAPH if in_package(m, "wavediff.client")):
        bad = [n for n in GRAPH[module] if ours(n) and not in_package(n, "wavediff.client")]
        assert not bad, f"{module} imports {bad}"
        forbidden = third_party(GRAPH[module]) & {"torch", "fastapi", "starlette", "uvicorn", "redis", "numpy"}
        assert not forbidden, f"{module} imports {sorted(forbidden)}"


def test_the_worker_never_speaks_http_and_only_its_runner_touches_the_core() -> None:
    runners = {"wavediff.worker.runner", "wavediff.worker.manipulate",
               "wavediff.worker.sandbox",  # the sandbox's child runs the upload stage of the core
               "wavediff.worker.uploads"}  # the invert and manipulation runners' shared upload stage
    for module in (m for m in GRAPH if in_package(m, "wavediff.worker")):
        http = third_party(GRAPH[module]) & HTTP
        assert not http, f"{module} imports {sorted(http)}"
        if module not in runners:
            core = [n for n in GRAPH[module] if in_package(n, "wavediff.models")]
            assert not core, f"{module} imports the numerical core {core}; only the job runners may"
    protocol = [n for n in GRAPH["wavediff.worker.protocol"] if ours(n)]
    assert all(in_package(n, "wavediff.client") for n in protocol), protocol


@pytest.mark.parametrize(("package", "forbidden"), [
    ("wavediff.models.representation", "wavediff.models.nn"),
    ("wavediff.models.diffusion", "wavediff.models.representation"),
    ("wavediff.models.inference", "wavediff.models.training"),
    ("wavediff.models.inference", "wavediff.cli"),
    ("wavediff.models", "wavediff.cli"),
])
def test_stage_rules(package: str, forbidden: str) -> None:
    for module in (m for m in GRAPH if in_package(m, package)):
        bad = [n for n in GRAPH[module] if in_package(n, forbidden)]
        assert not bad, f"{module} imports {bad}"


def test_no_import_cycles() -> None:
    """Tarjan's strongly connected components over our modules: every component is a single module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in (n for n in GRAPH[v] if n in GRAPH and n != v):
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
                cycles.append(sorted(component))

    for module in GRAPH:
        if module not in index:
            visit(module)
    assert not cycles, f"import cycles: {cycles}"
