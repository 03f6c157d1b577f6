"""The package's import graph: no cycles between modules (the layers themselves: ``lint-imports``, in CI)."""

import pytest

grimp = pytest.importorskip("grimp")


class TestImportGraph:
    def test_no_cycles(self):
        graph = grimp.build_graph("stn_stab", exclude_type_checking_imports=True)
        cycles = []
        for importer in sorted(graph.modules):
            for imported in sorted(graph.find_modules_directly_imported_by(importer)):
                if not imported.startswith("stn_stab") or imported == importer:
                    continue
                back = graph.find_shortest_chain(importer=imported, imported=importer)
                if back is not None:
                    cycles.append(" -> ".join((importer, *back)))
        assert cycles == []

    def test_nothing_below_the_cli_imports_it(self):
        graph = grimp.build_graph("stn_stab", exclude_type_checking_imports=True)
        importers = {m for m in graph.find_modules_that_directly_import("stn_stab.cli")}
        for module in graph.find_children("stn_stab.cli") | {"stn_stab.cli"}:
            importers |= graph.find_modules_that_directly_import(module)
        outside = sorted(m for m in importers if not m.startswith(("stn_stab.cli", "stn_stab.__main__")))
        assert outside == []
