"""The layout ARCHITECTURE.md describes: every path it names exists, tools/ has no flat
pile of modules, and no import circle ties the package together (modules anywhere, or tools/ folders)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = {"tankctl": REPO / "gen", "tankctl.runtime": REPO / "runtime", "tankctl.tools": REPO / "tools"}


def _modules() -> dict[str, tuple[Path, bool]]:
    """{dotted module name: (file, is a package)} of the whole importable package."""
    out = {}
    for pkg, root in ROOTS.items():
        for path in root.rglob("*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join([pkg] + (parts[:-1] if is_pkg else parts))] = (path, is_pkg)
    return out


def _imports(mods) -> dict[str, set[str]]:
    """Module -> the package modules it imports, lazy (function-level) imports included."""
    graph = {m: set() for m in mods}
    for mod, (path, is_pkg) in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module
                candidates = [f"{target}.{a.name}" for a in node.names] + [target]
            elif isinstance(node, ast.Import):
                candidates = [a.name for a in node.names]
            else:
                continue
            for c in candidates:  # `from pkg import module` is an edge to the module
                if c in mods and c != mod:
                    graph[mod].add(c)
                    break
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_one_that_imports_it_back():
    """The whole package (gen/, runtime/, tools/), lazy imports included: a function-level
    import that closes a circle is still a circle."""
    assert _cycles(_imports(_modules())) == []


def test_tools_folders_import_one_way():
    graph = _imports(_modules())

    def folder(m):
        return ".".join(m.split(".")[:3])

    folders: dict[str, set[str]] = {}
    for m, targets in graph.items():
        if m.startswith("tankctl.tools."):
            folders.setdefault(folder(m), set()).update(
                folder(t) for t in targets if t.startswith("tankctl.tools.") and folder(t) != folder(m))
    for targets in folders.values():
        targets &= set(folders)
    assert _cycles(folders) == []
    assert not any("tankctl.cli" in targets for m, targets in graph.items() if m.startswith("tankctl.tools"))


def test_tools_has_no_flat_pile():
    """tools/ holds folders only (and its package marker): every module sits in a folder of its role."""
    loose = sorted(p.name for p in (REPO / "tools").iterdir() if p.is_file() and p.name != "__init__.py")
    assert loose == []


def test_architecture_names_only_what_exists():
    """Every `path/` and `path/file.ext` ARCHITECTURE.md names is in the tree, and every folder
    of tools/ is in its table."""
    text = (REPO / "ARCHITECTURE.md").read_text()
    named = set(re.findall(r"`((?:gen|runtime|tools|tests)/[A-Za-z0-9_./-]*)`", text))
    assert len(named) > 20
    missing = sorted(p for p in named if not (REPO / p).exists())
    assert missing == []
    table = set(re.findall(r"^\| `(tools/[a-z_/]+)/` \|", text, flags=re.M))
    folders = {f"tools/{p.name}" for p in (REPO / "tools").iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders <= table, folders - table
    # relative names in the tools table resolve inside their folder
    for row in re.findall(r"^\| `(tools/[a-z_/]+)/` \| (.*) \|$", text, flags=re.M):
        folder, job = row
        for name in re.findall(r"`([a-z_]+\.(?:py|c))`", job):
            assert list((REPO / folder).rglob(name)), f"{folder}: {name}"


def test_docs_map_lists_every_page():
    docs = REPO / "tools" / "docs"
    listed = set(re.findall(r"\]\(([a-z-]+\.md)\)", (docs / "README.md").read_text()))
    pages = {p.name for p in docs.glob("*.md")} - {"README.md"}
    assert pages == listed
