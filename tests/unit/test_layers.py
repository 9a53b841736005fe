"""Imports run one way: data -> training -> detection -> pose -> evaluation -> predict -> run / cli.

docs/architecture.md states the rule. Every import counts, those inside functions too: a stage imports only
stages before it, the small top-level helper modules of pipelines/ (config, checkpoints, devices, run logs, the
console) import no stage, and the top-level folders (common, datagen, model, pipelines) import only those
before them.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
STAGES = ("data", "training", "detection", "pose", "evaluation", "predict")
TOP = ("common", "datagen", "model", "pipelines")
ORCHESTRATORS = ("pipelines.run", "pipelines.cli")


def _imports(path: Path) -> set[str]:
    """The modules ``path`` imports (absolute), with the modules of ``from X import name`` as X and X.name."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _module(path: Path) -> str:
    return ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")


def _rank(module: str) -> int | None:
    """The layer of a pipelines module: -1 the top-level helpers, 0.. the stages, len(STAGES) run / cli."""
    parts = module.split(".")
    if parts[0] != "pipelines" or len(parts) < 2:
        return None
    if module in ORCHESTRATORS or any(module.startswith(o + ".") for o in ORCHESTRATORS):
        return len(STAGES)
    return STAGES.index(parts[1]) if parts[1] in STAGES else -1


def _is_module(name: str) -> bool:
    path = REPO.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def test_stages_import_only_the_stages_before_them() -> None:
    wrong = []
    for path in sorted((REPO / "pipelines").rglob("*.py")):
        me = _module(path)
        mine = _rank(me)
        for name in _imports(path):
            theirs = _rank(name)
            if theirs is None or not _is_module(name) or name == "pipelines":
                continue
            if theirs > mine or (me == "pipelines.run" and name == "pipelines.cli"):
                wrong.append(f"{me} imports {name}")
    assert not wrong, "imports against the data flow:\n" + "\n".join(wrong)


def test_top_level_folders_import_only_those_before_them() -> None:
    wrong = []
    for i, top in enumerate(TOP):
        for path in sorted((REPO / top).rglob("*.py")):
            for name in _imports(path):
                first = name.split(".")[0]
                if first in TOP and TOP.index(first) > i:
                    wrong.append(f"{_module(path)} imports {name}")
    assert not wrong, "\n".join(wrong)


def test_the_checker_sees_a_wrong_import(tmp_path) -> None:
    """The rule as the first test applies it: a pose module importing evaluation is caught."""
    assert _rank("pipelines.pose.refine") < _rank("pipelines.evaluation.protocol")
    assert _rank("pipelines.config") == -1 and _rank("pipelines.run") == len(STAGES)
    (tmp_path / "m.py").write_text("def f():\n    from pipelines.evaluation.protocol import evaluate\n")
    assert "pipelines.evaluation.protocol" in _imports(tmp_path / "m.py")
