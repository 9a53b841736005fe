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


RELATIVE = "<a relative import>"  # this project imports absolutely, so a relative import is flagged as such


def _imports(path: Path) -> set[str]:
    """The modules ``path`` imports (absolute), with the modules of ``from X import name`` as X and X.name, and the
    constant names given to ``importlib.import_module`` / ``__import__``; RELATIVE for a relative import."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                out.add(RELATIVE)
            elif node.module:
                out.add(node.module)
                out |= {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name in ("import_module", "__import__"):
                out.add(node.args[0].value)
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


def _wrong(me: str, names: set[str]) -> list[str]:
    """The imports of module ``me`` against the rule."""
    mine = -1 if me == "pipelines" else _rank(me)
    wrong = [f"{me} imports relatively" for n in names if n == RELATIVE]
    for name in sorted(names - {RELATIVE}):
        theirs = _rank(name)
        if theirs is None or not _is_module(name):
            continue
        if theirs > mine or (me == "pipelines.run" and name == "pipelines.cli"):
            wrong.append(f"{me} imports {name}")
    return wrong


def test_stages_import_only_the_stages_before_them() -> None:
    wrong = [w for path in sorted((REPO / "pipelines").rglob("*.py")) for w in _wrong(_module(path), _imports(path))]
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
    """The rule as the first test applies it: a pose module that imports evaluation, in a function, relatively or
    through importlib, and a helper module that imports a stage, are caught; the data flow's own imports are not."""
    (tmp_path / "m.py").write_text("import importlib\n\n\ndef f():\n"
                                   "    from pipelines.evaluation.protocol import evaluate\n"
                                   "    from ..evaluation import iou\n"
                                   "    importlib.import_module('pipelines.evaluation.matching')\n")
    assert _wrong("pipelines.pose.refine", _imports(tmp_path / "m.py")) == [
        "pipelines.pose.refine imports relatively", "pipelines.pose.refine imports pipelines.evaluation.matching",
        "pipelines.pose.refine imports pipelines.evaluation.protocol"]
    assert _wrong("pipelines.device", {"pipelines.training.loop"}) == [
        "pipelines.device imports pipelines.training.loop"]
    assert _wrong("pipelines.run", {"pipelines.cli"}) == ["pipelines.run imports pipelines.cli"]
    assert _wrong("pipelines.evaluation.protocol", {"pipelines.pose.geometry", "pipelines.config", "numpy"}) == []
