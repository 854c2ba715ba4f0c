"""dvc.yaml's code deps cannot drift: each stage lists every module its entry point imports.

A stage's entry module (``python -m stages.<x>.<y>`` in its cmd) and everything it imports inside
``stages/`` — transitively, lazy imports in functions included — must be in the stage's ``deps``;
otherwise an edit there would not rerun what it changes. ``stages/params.py`` is the one exception
(see dvc.yaml's header: DVC tracks each stage's params sections itself).
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
EXEMPT = {"stages/params.py"}


def module_file(name: str) -> Path | None:
    """The file of module ``stages.a.b`` (a .py or a package's __init__.py), or None."""
    rel = Path(*name.split("."))
    for cand in (ROOT / rel.with_suffix(".py"), ROOT / rel / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def imported_modules(path: Path) -> set[str]:
    """Every ``stages.*`` module a file imports, at any depth of its code."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("stages")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.startswith("stages"):
            out.add(node.module)
            for a in node.names:                     # `from stages.x import y`: y may be a module
                if module_file(f"{node.module}.{a.name}") is not None:
                    out.add(f"{node.module}.{a.name}")
    return out


def _has_code(path: Path) -> bool:
    """More than a docstring (a package's docstring changes no stage's output)."""
    body = ast.parse(path.read_text()).body
    return any(not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)) for n in body)


def closure(entry: str) -> set[str]:
    """Repo-relative files of ``entry`` and everything it imports inside stages/, transitively."""
    seen: set[str] = set()
    todo = [entry, f"{entry}.__main__"]          # a package entry (python -m a.b) runs a/b/__main__.py
    files: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        f = module_file(name)
        if f is None:
            continue
        if f.name != "__init__.py" or _has_code(f):
            files.add(f.relative_to(ROOT).as_posix())
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(2, len(parts))]     # parent packages run too
        todo += sorted(imported_modules(f))
    return files - EXEMPT


def stages() -> dict[str, dict]:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def entry_module(stage: dict) -> str:
    cmd = stage["do"]["cmd"] if "do" in stage else stage["cmd"]
    m = re.search(r"python -m (stages(?:\.\w+)+)", cmd)
    assert m, f"cmd {cmd!r} does not run a stages module"
    return m.group(1)


@pytest.mark.parametrize("name", sorted(stages()))
def test_stage_deps_hold_the_import_closure(name):
    stage = stages()[name]
    deps = set((stage["do"] if "do" in stage else stage)["deps"])
    missing = sorted(closure(entry_module(stage)) - deps)
    assert not missing, f"stage {name}: dvc.yaml deps lack {missing}"
    listed = sorted(d for d in deps if d.endswith(".py") and not (ROOT / d).is_file())
    assert not listed, f"stage {name}: deps list files that do not exist: {listed}"


def test_closure_follows_lazy_and_from_imports(tmp_path):
    # the predict stage imports stages.predict.confidnet at module level and the explainers lazily
    files = closure("stages.predict.obstacles")
    assert {"stages/predict/obstacles/__main__.py", "stages/predict/explain.py", "stages/predict/confidnet.py",
            "stages/encode/interpreter.py", "stages/artifacts.py"} <= files
    assert "stages/params.py" not in files


def test_nothing_upstream_imports_from_downstream():
    """Code in stage order: simulate imports no train/record/cluster/encode/predict module, train
    none of record onwards, and so on (the shared light modules stages.params, stages.artifacts and
    stages.schemas sit outside the order)."""
    order = ["simulate", "train", "record", "encode", "cluster", "predict", "online"]
    for path in sorted((ROOT / "stages").rglob("*.py")):
        rel = path.relative_to(ROOT / "stages").parts
        if len(rel) < 2 or rel[0] not in order:
            continue
        later = tuple(f"stages.{s}" for s in order[order.index(rel[0]) + 1:])
        bad = sorted(m for m in imported_modules(path) if later and m.startswith(later))
        assert not bad, f"{path.relative_to(ROOT)} (stage {rel[0]}) imports downstream {bad}"
