"""No import cycle between modules of the product packages, and the contracts' lists complete.

The graph is grimp's (import-linter's own): every ``import`` statement of ``roadload``,
``roadload_cli``, ``roadload_service`` and ``roadload_worker``, those inside functions included
(a lazy import that closes a loop is still a loop, merely hidden until the call). Imports under
``if TYPE_CHECKING:`` are counted too: a cycle only the type checker sees is still two modules
that cannot be understood one without the other, and keeping the rule strict costs nothing
today. A package's ``__init__`` counts as its own module: ``roadload`` importing
``roadload._result`` while ``roadload._result`` imports ``roadload`` is a cycle.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("roadload", "roadload_cli", "roadload_service", "roadload_worker")


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Return the strongly connected components of more than one module (Tarjan, iterative)."""
    modules = sorted(graph.modules)
    edges = {m: sorted(graph.find_modules_directly_imported_by(m) & graph.modules) for m in modules}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in modules:
        if start in index:
            continue
        work: list[tuple[str, int]] = [(start, 0)]
        while work:
            node, child = work.pop()
            if child == 0:
                index[node] = low[node] = len(index)
                stack.append(node)
                on_stack.add(node)
            if child < len(edges[node]):
                work.append((node, child + 1))
                target = edges[node][child]
                if target not in index:
                    work.append((target, 0))
                elif target in on_stack:
                    low[node] = min(low[node], index[target])
                continue
            if work:  # back in the parent: carry the low-link up
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_cycle_finder_finds_a_cycle() -> None:
    """The finder itself: a known two-module loop and a three-module loop are reported."""

    edges = {"a": {"b"}, "b": {"a", "c"}, "c": {"d"}, "d": {"e"}, "e": {"c"}}

    class Fake:
        modules = frozenset(edges)

        def find_modules_directly_imported_by(self, module: str) -> set[str]:
            return edges[module]

    assert sorted(_cycles(Fake())) == [["a", "b"], ["c", "d", "e"]]  # type: ignore[arg-type]


def test_no_import_cycle_between_modules() -> None:
    """Backend and worker: no strongly connected component of more than one module."""
    graph = grimp.build_graph(*PACKAGES, exclude_type_checking_imports=False)
    cycles = _cycles(graph)
    described = []
    for component in cycles:
        members = set(component)
        links = [
            f"{a} -> {b}"
            for a in component
            for b in sorted(graph.find_modules_directly_imported_by(a) & members)
        ]
        described.append("; ".join(links))
    assert not cycles, "import cycles:\n" + "\n".join(described)


def test_private_module_contract_lists_every_private_module() -> None:
    """import-linter's wildcards replace whole names only, so the contract lists the modules."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contracts = config["tool"]["importlinter"]["contracts"]
    private = [c for c in contracts if "roadload._campaign" in c.get("forbidden_modules", [])]
    assert len(private) == 1, "one contract forbids roadload's private modules"
    listed = set(private[0]["forbidden_modules"])
    on_disk = {f"roadload.{p.stem}" for p in (ROOT / "backend" / "roadload").glob("_*.py")}
    on_disk.discard("roadload.__init__")
    assert on_disk, "backend/roadload/_*.py found"
    assert listed == on_disk, (
        f"missing from the contract: {sorted(on_disk - listed)}; "
        f"listed but gone: {sorted(listed - on_disk)}"
    )
    outside_the_core = {"roadload_cli", "roadload_service", "roadload_worker"}
    assert set(private[0]["source_modules"]) == outside_the_core
