"""The import rules of DESIGN.md, checked on the source: who may import whom."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# openemma's parts and the parts each may import (DESIGN.md, "Layout"). Leaves import nothing of ours,
# but metrics integrates pairs with kinematics to score them, and pdm also places footprints with safety.
ALLOWED = {
    "paths": set(), "categories": set(), "geometry": set(), "kinematics": set(), "metrics": {"kinematics"},
    "parsing": set(), "prompts": {"paths"}, "backbones": set(), "safety": set(), "pdm": {"kinematics", "safety"},
    "logs": {"evaluation"},
    "data": {"geometry", "paths", "pdm", "safety"},
    "demo": {"categories", "data", "geometry", "paths"},
    "detection": {"categories", "data", "geometry", "paths"},
    "planner": {"backbones", "data", "kinematics", "parsing", "prompts"},
    "evaluation": {"backbones", "data", "kinematics", "metrics", "parsing", "planner", "detection", "paths",
                   "prompts", "safety"},
    "render": {"data", "geometry", "metrics", "evaluation"},
    "export": {"data", "evaluation", "geometry", "metrics", "render"},
    "report": {"data", "evaluation", "metrics", "render"},
    "closed_loop": {"data", "demo", "evaluation", "geometry", "kinematics", "pdm", "planner", "render", "safety"},
    "cli": {"backbones", "data", "detection", "evaluation", "export", "logs", "metrics", "paths", "planner",
            "prompts", "render", "report", "closed_loop"},
}
LAZY_ONLY = {("data", "demo")}  # allowed inside a function only: `import openemma.data` never loads the generator
UI = ("viser", "inspector")  # openemma is a library: no UI code


def _imports(path: Path):
    """(module name, inside a function) for every import of a file."""
    tree = ast.parse(path.read_text())
    in_function = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_function.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}: relative import; openemma imports by full name")
        names = [node.module] if isinstance(node, ast.ImportFrom) else \
            [a.name for a in node.names] if isinstance(node, ast.Import) else []
        for name in names:
            yield name, id(node) in in_function


def test_every_part_of_openemma_imports_only_what_design_allows():
    seen_parts = set()
    problems = []
    for path in sorted((REPO / "openemma").rglob("*.py")):
        rel = path.relative_to(REPO / "openemma").parts
        part = rel[0].removesuffix(".py")
        if part == "__init__":
            continue
        seen_parts.add(part)
        for name, lazy in _imports(path):
            top = name.split(".")
            if top[0] in UI:
                problems.append(f"{path.relative_to(REPO)} imports {name} (UI code)")
            if top[0] != "openemma" or len(top) < 2 or top[1] == part:
                continue
            target = top[1]
            if target in ALLOWED.get(part, set()):
                continue
            if (part, target) in LAZY_ONLY and lazy:
                continue
            problems.append(f"{path.relative_to(REPO)} imports {name}")
    assert not problems, "\n".join(problems)
    assert seen_parts == set(ALLOWED), f"parts not in the rules: {seen_parts ^ set(ALLOWED)}"


def test_nothing_outside_the_inspector_imports_it():
    for path in (REPO / "openemma").rglob("*.py"):
        assert all(not n.startswith("inspector") for n, _ in _imports(path)), path


# One fresh interpreter for both import checks (each start and `import openemma.data` costs about a second):
# what `import openemma.data` loaded, then what the tab model and the controllers added. The first import
# cannot hide a load from the second: a module the data API loaded would fail the first check.
IMPORTS = """
import json, sys
import openemma.data
data = sorted(m for m in sys.modules if m.startswith(('viser', 'openemma.demo', 'torch', 'transformers', 'nuscenes',
                                                     'matplotlib')))
import inspector.tab_model, inspector.tab_types, inspector.controllers.planning, inspector.controllers.scene_run
import inspector.controllers.recording, inspector.controllers.play, inspector.controllers.detection
print(json.dumps({"data": data, "tab": sorted(m for m in sys.modules if m.split('.')[0] == 'viser')}))
"""


@pytest.fixture(scope="module")
def loaded() -> dict[str, list[str]]:
    """The modules loaded by `import openemma.data` ("data") and by the tab model and controllers ("tab")."""
    out = subprocess.run([sys.executable, "-c", IMPORTS], capture_output=True, text=True, check=True, cwd=REPO)
    return json.loads(out.stdout.splitlines()[-1])


def test_importing_the_data_api_loads_no_ui_library_no_generator_and_not_the_devkit(loaded):
    """The devkit (about 2 s to import: it loads matplotlib) loads on first use of `ds.nusc`, not at start."""
    assert loaded["data"] == []


def _inspector_imports(path: Path) -> set[str]:
    """The inspector modules a file of the inspector imports, as absolute names (relative imports resolved)."""
    package = ".".join(path.relative_to(REPO).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(p for p in (base, node.module or "") if p) if node.level else node.module or ""
            out.update(f"{module}.{a.name}" for a in node.names)  # `from . import x` names a module too
            out.add(module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return {m for m in out if m.startswith("inspector")}


def test_panels_import_no_controller_or_session_and_controllers_no_panel():
    problems = []
    for path in sorted((REPO / "inspector").rglob("*.py")):
        rel = path.relative_to(REPO / "inspector").parts
        names = _inspector_imports(path)
        if rel[0] == "panels":
            problems += [f"{path.relative_to(REPO)} imports {n}" for n in names
                         if n.startswith(("inspector.controllers", "inspector.session"))]
        if rel[0] == "controllers":
            problems += [f"{path.relative_to(REPO)} imports {n}" for n in names
                         if n.startswith(("inspector.panels", "inspector.session"))]
    assert not problems, "\n".join(problems)


def test_the_tab_model_and_the_controllers_load_no_viser(loaded):
    assert loaded["tab"] == []
