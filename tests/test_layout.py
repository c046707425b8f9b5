"""The package is laid out by stage of the data's way, and its imports run one way, down the
stages: a module may import only from its own stage and the stages before it."""
from __future__ import annotations

import ast
from pathlib import Path

import flexid

PACKAGE = Path(flexid.__file__).resolve().parent
SHARED = {"__init__", "errors", "atomic", "config", "progress"}
# What each stage may import besides itself. ``shared`` is the top level: errors, atomic writes,
# config composition, progress bars; the public API (``flexid/__init__.py``) re-exports the data stage.
MAY_IMPORT = {
    "shared": set(),
    "data": {"shared"},
    "simulator": {"shared", "data"},
    "models": {"shared", "data"},
    "training": {"shared", "data", "models"},
    "evaluation": {"shared", "data", "models", "training"},
    "online": {"shared", "data", "models", "training", "evaluation"},
    "aero": {"shared", "data", "models", "training", "evaluation"},
    "export": {"shared", "data", "models", "training"},
    "cli": {"shared", "data", "simulator", "models", "training", "evaluation", "online", "aero", "export"},
}


def stage_of(module: str) -> str:
    """``flexid.data.sortie`` -> ``data``; ``flexid.errors`` and ``flexid`` -> ``shared``."""
    parts = module.split(".")
    return "shared" if len(parts) < 2 or parts[1] in SHARED else parts[1]


def flexid_imports(path: Path) -> set[str]:
    """Every flexid module a file imports, at its top or inside functions."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names if a.name.split(".")[0] == "flexid"}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == "flexid":
            names.add(node.module)
    return names


def test_the_top_level_holds_only_what_every_stage_shares():
    modules = {p.stem for p in PACKAGE.glob("*.py")}
    assert modules == SHARED
    stages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()} - {"conf"}
    assert stages == set(MAY_IMPORT) - {"shared"}


def test_every_stage_says_what_it_does_reads_and_hands_on():
    for stage in set(MAY_IMPORT) - {"shared"}:
        doc = ast.get_docstring(ast.parse((PACKAGE / stage / "__init__.py").read_text()))
        assert doc and len(doc.split()) >= 20, stage


def test_imports_run_down_the_stages():
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE)
        own = "shared" if len(relative.parts) == 1 else relative.parts[0]
        if relative.parts == ("__init__.py",):
            continue  # the public API re-exports the data stage's sortie reader and writer
        for module in flexid_imports(path):
            other = stage_of(module)
            if other != own and other not in MAY_IMPORT[own]:
                wrong.append(f"{relative} ({own}) imports {module} ({other})")
    assert not wrong, "imports that run up the stages:\n" + "\n".join(wrong)


def test_the_rule_catches_an_import_that_runs_up(tmp_path):
    upward = tmp_path / "datamodule.py"
    upward.write_text("def f():\n    from flexid.aero.coefficients import coefficient_sortie\n")
    (module,) = flexid_imports(upward)
    assert stage_of(module) == "aero" and "aero" not in MAY_IMPORT["data"]
    assert stage_of("flexid") == stage_of("flexid.errors") == "shared"
