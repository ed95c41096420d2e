"""Check which way the top-level packages import one another (issue 34); stdlib only.

    python scripts/check_imports.py [ROOT]      exit 0: clean; exit 1: each violation as file:line

Reads every .py file under the packages below (imports anywhere in a file count: at the top, in
functions, under `if TYPE_CHECKING:`, and `importlib.import_module("literal")`) and builds the
package-level import graph. Two rules:

1. An import from one package into another must be an edge of ALLOWED:
   - `vlfly_common` is the shared leaf (errors both sides raise): it imports none of the others;
   - `models` (encoder, retriever, planner) imports only `vlfly_common`, never `companion`: the
     models run onboard and on a workstation, with or without the app;
   - `companion` (the onboard app) imports `models` and `vlfly_common`, never `sitl`: the
     simulator reaches the app only over its wires (MAVLink, Tello SDK, RTP video);
   - `sitl` imports those three: it drives the app over those wires, evaluates the models and
     launches the companion's entry points;
   - `vlfly_tools` (the full `vlfly` command line, the demo, route recording) imports all four,
     and none of them imports it: the workstation tools sit on top.
   ALLOW_LISTED holds imports tolerated against these rules while code waits to move; it is
   empty since issue 34 moved the simulator tools out of `companion` into `vlfly_tools`. An
   entry that no longer matches is reported, so the list only shrinks.
2. No cycle between the packages in the graph that remains (the allow-listed imports left out):
   a cycle is printed as a chain of packages, each link with one file:line that makes it.
"""

from __future__ import annotations

import ast
import itertools
import sys
from dataclasses import dataclass
from pathlib import Path

PACKAGES = ("companion", "models", "sitl", "vlfly_common", "vlfly_tools")
ALLOWED: dict[str, frozenset[str]] = {
    "vlfly_common": frozenset(),
    "models": frozenset({"vlfly_common"}),
    "companion": frozenset({"models", "vlfly_common"}),
    "sitl": frozenset({"companion", "models", "vlfly_common"}),
    "vlfly_tools": frozenset({"companion", "models", "sitl", "vlfly_common"}),
}
# (file, imported module or a package prefix of it): imports that break the rules above but are
# tolerated until their code moves. Empty: issue 34 moved the last ones (the demo, route
# recording and the CLI's `vlfly sim` / `eval` / `train data` launchers) into vlfly_tools.
# Do not add to this list; move the code instead.
ALLOW_LISTED: tuple[tuple[str, str], ...] = ()
SKIP_DIRS = {".venv", "venv", ".git", "__pycache__", "build", "dist", "out", "node_modules"}


@dataclass(frozen=True)
class Import:
    path: str  # relative to the root, with forward slashes
    line: int
    source: str  # the importing package
    module: str  # the imported module, absolute

    @property
    def target(self) -> str:
        return self.module.split(".")[0]

    def where(self) -> str:
        return f"{self.path}:{self.line}"


def _imported_modules(tree: ast.AST) -> list[tuple[int, str]]:
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module:  # relative imports stay inside the package
                found.append((node.lineno, node.module))
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and (
                (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                or (isinstance(node.func, ast.Name) and node.func.id == "import_module")
            )
        ):
            found.append((node.lineno, node.args[0].value))
    return found


def collect(root: Path) -> tuple[list[Import], list[str]]:
    """Every import between the packages under `root`, and the files that did not parse."""
    imports: list[Import] = []
    unreadable: list[str] = []
    for package in PACKAGES:
        base = root / package
        if not base.is_dir():
            continue
        for file in sorted(base.rglob("*.py")):
            if SKIP_DIRS.intersection(file.relative_to(root).parts):
                continue
            rel = file.relative_to(root).as_posix()
            try:
                tree = ast.parse(file.read_text(encoding="utf-8"), filename=rel)
            except (SyntaxError, UnicodeDecodeError, ValueError) as error:
                unreadable.append(f"{rel}: cannot parse ({error})")
                continue
            for line, module in _imported_modules(tree):
                top = module.split(".")[0]
                if top in PACKAGES and top != package:
                    imports.append(Import(rel, line, package, module))
    return imports, unreadable


def _allow_listed(imp: Import) -> tuple[str, str] | None:
    for entry in ALLOW_LISTED:
        path, prefix = entry
        if imp.path == path and (imp.module == prefix or imp.module.startswith(prefix + ".")):
            return entry
    return None


def find_cycle(edges: dict[str, dict[str, Import]]) -> list[str] | None:
    """One cycle of packages (first == last) in the graph, or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, {})):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def check(root: Path) -> tuple[list[str], list[str]]:
    """(errors, notes) for the tree at `root`."""
    imports, errors = collect(root)
    notes: list[str] = []
    used: set[tuple[str, str]] = set()
    edges: dict[str, dict[str, Import]] = {}
    for imp in imports:
        entry = _allow_listed(imp)
        if entry is not None:
            used.add(entry)
            continue
        edges.setdefault(imp.source, {}).setdefault(imp.target, imp)
        if imp.target not in ALLOWED[imp.source]:
            why = (
                "models/ must not import companion (put shared types in vlfly_common)"
                if (imp.source, imp.target) == ("models", "companion")
                else f"{imp.source} must not import {imp.target}"
            )
            errors.append(f"{imp.where()}: imports {imp.module}: {why}")
    cycle = find_cycle(edges)
    if cycle is not None:
        links = ", ".join(
            f"{a} -> {b} ({edges[a][b].where()})" for a, b in itertools.pairwise(cycle)
        )
        errors.append(f"package import cycle {' -> '.join(cycle)}: {links}")
    for path, prefix in ALLOW_LISTED:
        if (path, prefix) not in used and (root / path).exists():
            notes.append(f"allow-list entry ({path}, {prefix}) matches nothing: remove it")
    return errors, notes


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    root = Path(args[0]) if args else Path(__file__).resolve().parents[1]
    errors, notes = check(root)
    for note in notes:
        print(f"note: {note}")
    for error in errors:
        print(error)
    if errors:
        print(f"check_imports: {len(errors)} problem(s) (see scripts/check_imports.py)")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
