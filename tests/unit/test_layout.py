"""The layout shows the architecture, and stage entries stay thin (issue 24 §1–2).

* In ``stages/cluster/`` and ``stages/predict/`` the domain-agnostic core sits at the folder's root
  and each domain's front end in its own subpackage (``pursuit/``, ``obstacles/``); the pursuit
  tokens are encode's second front end (``stages/encode/pursuit/``). No core module imports a front
  end or a domain's chain, and no front end imports the other domain's — transitively, lazy imports
  included (the closure of :mod:`tests.unit.test_stage_deps`).
* Every stage entry's ``main`` reads, calls named functions and writes: at most 80 lines, no nested
  functions; and no function in ``stages/`` runs past 80 lines of its own (nested functions, such as
  a FastAPI factory's routes, counted apart).
"""
from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

from tests.unit.test_stage_deps import ROOT, closure, entry_module, stages

MAX_LINES = 80
FRONT_ENDS = {"pursuit": ("stages/cluster/pursuit/", "stages/predict/pursuit/", "stages/encode/pursuit/"),
              "obstacles": ("stages/cluster/obstacles/", "stages/predict/obstacles/")}
# each domain's own chain up to its recording: simulator, training, recording (and the obstacle encoder)
CHAINS = {"pursuit": ("stages/simulate/pursuit.py", "stages/simulate/games.py", "stages/simulate/env.py",
                      "stages/simulate/play.py", "stages/simulate/dynamics.py", "stages/simulate/tracker.py",
                      "stages/simulate/baselines.py", "stages/simulate/render.py", "stages/simulate/scenarios.py",
                      "stages/train/pursuit.py", "stages/train/ddpg.py", "stages/train/pursuit_policy.py",
                      "stages/record/pursuit.py"),
          "obstacles": ("stages/simulate/obstacles.py", "stages/simulate/world.py", "stages/simulate/frames.py",
                        "stages/simulate/camera.py", "stages/simulate/lidar.py", "stages/simulate/labels.py",
                        "stages/train/obstacles.py", "stages/train/classifier.py", "stages/record/obstacles.py",
                        "stages/record/recording.py", "stages/record/obstacle_inference.py",
                        "stages/encode/obstacles.py", "stages/encode/image_words.py", "stages/encode/experience.py")}
OTHER = {"pursuit": "obstacles", "obstacles": "pursuit"}


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def core_modules() -> list[str]:
    return [_module(p) for folder in ("cluster", "predict") for p in sorted((ROOT / "stages" / folder).glob("*.py"))
            if p.name != "__init__.py"]


def front_end_modules(domain: str) -> list[str]:
    return [_module(p) for prefix in FRONT_ENDS[domain] for p in sorted((ROOT / prefix).glob("*.py"))]


def _domain_files(files: set[str], domain: str) -> list[str]:
    return sorted(f for f in files if f.startswith(FRONT_ENDS[domain]) or f in CHAINS[domain])


def test_the_layout_is_as_documented():
    for prefix in (*FRONT_ENDS["pursuit"], *FRONT_ENDS["obstacles"]):
        assert (ROOT / prefix / "__init__.py").is_file(), f"{prefix}: not a package"
    for entry in ("cluster/pursuit", "cluster/obstacles", "predict/pursuit", "predict/obstacles"):
        assert (ROOT / "stages" / entry / "__main__.py").is_file(), f"stages/{entry}: the stage entry is missing"
    assert len(core_modules()) >= 10
    assert not list((ROOT / "stages/cluster").glob("pursuit_*.py")) and not list((ROOT / "stages/predict").glob("pursuit_*.py"))


@pytest.mark.parametrize("module", core_modules())
def test_core_imports_no_front_end_and_no_domain_chain(module):
    files = closure(module)
    bad = _domain_files(files, "pursuit") + _domain_files(files, "obstacles")
    assert not bad, f"{module} (domain-agnostic core) imports domain code: {bad}"


@pytest.mark.parametrize("domain,module", [(d, m) for d in FRONT_ENDS for m in front_end_modules(d)])
def test_front_end_imports_nothing_of_the_other_domain(domain, module):
    bad = _domain_files(closure(module), OTHER[domain])
    assert not bad, f"{module} ({domain} front end) imports the {OTHER[domain]} domain: {bad}"


def own_lines(fn: ast.AST) -> int:
    """A function's lines less those of the functions and classes nested in it."""
    nested = 0
    todo = list(ast.iter_child_nodes(fn))
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            nested += node.end_lineno - node.lineno + 1
        else:
            todo.extend(ast.iter_child_nodes(node))
    return fn.end_lineno - fn.lineno + 1 - nested


def long_functions(source: str, limit: int = MAX_LINES) -> list[tuple[str, int]]:
    tree = ast.parse(source)
    return [(n.name, own_lines(n)) for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and own_lines(n) > limit]


def test_the_line_count_sees_long_functions_and_counts_nested_ones_apart():
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    inner = "\n".join(f"        y{i} = {i}" for i in range(85))
    assert long_functions(f"def long():\n{body}\n") == [("long", 86)]
    assert long_functions(f"def outer():\n    def inner():\n{inner}\n    return inner\n") == [("inner", 86)]
    assert long_functions(textwrap.dedent("""
        def short():
            return 1
    """)) == []


def test_no_function_in_stages_runs_past_80_lines_of_its_own():
    bad = [f"{p.relative_to(ROOT)}:{name} ({n} lines)" for p in sorted((ROOT / "stages").rglob("*.py"))
           for name, n in long_functions(p.read_text())]
    assert not bad, f"functions over {MAX_LINES} lines: {bad}"


@pytest.mark.parametrize("name", sorted(stages()))
def test_every_stage_entry_is_thin(name):
    module = entry_module(stages()[name])
    rel = Path(*module.split("."))
    path = ROOT / rel / "__main__.py" if (ROOT / rel).is_dir() else (ROOT / rel).with_suffix(".py")
    mains = [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.FunctionDef) and n.name == "main"]
    assert len(mains) == 1, f"{path.relative_to(ROOT)}: no single main()"
    main = mains[0]
    nested = [n.name for n in ast.walk(main) if n is not main and isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    assert not nested, f"{path.relative_to(ROOT)}: main() nests {nested}"
    assert main.end_lineno - main.lineno + 1 <= MAX_LINES, f"{path.relative_to(ROOT)}: main() over {MAX_LINES} lines"
