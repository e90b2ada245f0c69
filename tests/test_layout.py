"""The import graph of the package has no circles: each module imports only modules below it in
the flow files -> parameters -> physics -> solver -> results -> report (README.md, Layout). Imports
inside functions count as much as those at the top. The package itself (``effcompare/__init__.py``,
whose API names are imported on first use) is not a node: every module is loaded under it.

And every public function of the package has its parameters and its return annotated (mypy checks
the bodies against them), but for the modules listed in UNANNOTATED."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "effcompare"

# circles not yet taken apart, each with its reason (a new one fails the test)
KNOWN: set[frozenset[str]] = set()


def _graph() -> dict[str, set[str]]:
    mods = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = f
    graph: dict[str, set[str]] = {m: set() for m in mods if m != "effcompare"}
    for m in graph:
        f = mods[m]
        pkg = m if f.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                names = [target, *(f"{target}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            graph[m] |= {n for n in names if n in graph and n != m}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[frozenset[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    circles = _circles(_graph())
    new = [sorted(c) for c in circles if c not in KNOWN]
    assert not new, f"modules that import each other: {new}"


def test_the_circle_finder_finds_a_circle():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset({"a", "b", "c"})]
    assert _circles({"a": {"b"}, "b": set()}) == []


# Modules whose public functions may lack annotations, each with its reason (none today). A module
# that becomes fully annotated leaves this set: test_exempt_modules_still_lack_annotations fails
# until it does.
UNANNOTATED: set[str] = set()


def _unannotated(source: str) -> list[str]:
    """Public functions of a module (module level, and methods of its public classes, nested
    classes included; names without a leading underscore) lacking a parameter or return
    annotation, as ``name (line): what is missing``. ``self`` and ``cls`` need none."""
    found = []

    def visit(body: list[ast.stmt], owner: str | None) -> None:
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                visit(node.body, f"{owner}.{node.name}" if owner else node.name)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
                a = node.args
                params = [*a.posonlyargs, *a.args, *a.kwonlyargs, *(p for p in (a.vararg, a.kwarg) if p)]
                if owner and params and params[0].arg in ("self", "cls"):
                    params = params[1:]
                missing = [p.arg for p in params if p.annotation is None]
                if node.returns is None:
                    missing.append("return")
                if missing:
                    name = f"{owner}.{node.name}" if owner else node.name
                    found.append(f"{name} (line {node.lineno}): {', '.join(missing)}")

    visit(ast.parse(source).body, None)
    return found


def _by_module() -> dict[str, list[str]]:
    return {
        f.relative_to(PACKAGE.parent).as_posix(): _unannotated(f.read_text(encoding="utf-8"))
        for f in sorted(PACKAGE.rglob("*.py"))
    }


def test_public_functions_are_annotated():
    missing = {m: found for m, found in _by_module().items() if found and m not in UNANNOTATED}
    assert not missing, f"public functions without annotations: {missing}"


def test_exempt_modules_still_lack_annotations():
    modules = _by_module()
    assert UNANNOTATED <= set(modules), f"exempt modules that do not exist: {UNANNOTATED - set(modules)}"
    done = sorted(m for m in UNANNOTATED if not modules[m])
    assert not done, f"fully annotated now, so take them off UNANNOTATED: {done}"


def test_the_annotation_check_finds_what_is_missing():
    src = '''
def typed(x: int, *a: int, k: str = "", **kw: int) -> int: ...
def bare(x, y: int): ...
def _private(x): ...
class Public:
    def method(self, v: float) -> None: ...
    @classmethod
    def build(cls, v) -> "Public": ...
    @staticmethod
    def helper(v: float): ...
    class Inner:
        def deep(self, w) -> None: ...
class _Hidden:
    def method(self, v): ...
'''
    assert _unannotated(src) == [
        "bare (line 3): x, return",
        "Public.build (line 8): v",
        "Public.helper (line 10): return",
        "Public.Inner.deep (line 12): w",
    ]
