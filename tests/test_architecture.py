"""docs/architecture.md's import rule, checked: `quadsil` → `gcs_scripts`, `quadsil_lab` → `autopilot`, `simulator`
→ `quadsil_common`; `autopilot` and `simulator` never import each other, nor `gcs_scripts` and `quadsil_lab`.

Every import statement of every module counts, also those inside functions (a lazy import is still a
dependency). The oracle is the rule as the page states it, not a list of today's imports.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OURS = ("quadsil", "gcs_scripts", "quadsil_lab", "autopilot", "simulator", "quadsil_common")
# what each package may import of ours, besides itself
ALLOWED = {
    "quadsil": {"gcs_scripts", "quadsil_lab", "autopilot", "simulator", "quadsil_common"},
    "gcs_scripts": {"autopilot", "simulator", "quadsil_common"},
    "quadsil_lab": {"autopilot", "simulator", "quadsil_common"},
    "autopilot": {"quadsil_common"},
    "simulator": {"quadsil_common"},
    "quadsil_common": set(),
}


def imports_of(path: Path) -> set[tuple[str, int]]:
    """(our top-level package, line) of every import in ``path``."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        out |= {(n.split(".")[0], node.lineno) for n in names if n.split(".")[0] in OURS}
    return out


@pytest.mark.parametrize("package", OURS)
def test_each_package_imports_only_what_the_architecture_allows(package):
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for imported, line in sorted(imports_of(path)):
            if imported != package and imported not in ALLOWED[package]:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {imported}")
    assert not bad, "\n".join(bad)


def test_the_checker_sees_lazy_and_from_imports(tmp_path):
    """The oracle's own check: an import inside a function and a `from` import both count."""
    p = tmp_path / "m.py"
    p.write_text("import os\nfrom autopilot.control import KINDS\n\ndef f():\n    import simulator.hold\n")
    assert imports_of(p) == {("autopilot", 2), ("simulator", 5)}
