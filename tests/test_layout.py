"""The code's shape: one owner of the run directory's file names, experiment modules a reader can hold."""

import ast
from pathlib import Path

from icrl_bench import rundir

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("icrl_bench", "cli", "icsdice", "baselines", "registry", "benchmarks")
OWNER = ROOT / "icrl_bench" / "rundir.py"


def _code_strings(path: Path) -> list[tuple[int, str]]:
    """Every string constant of a module outside its docstrings, with its line."""
    tree = ast.parse(path.read_text())
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    return [(n.lineno, n.value) for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docstrings]


def _sources() -> list[Path]:
    files = []
    for folder in SOURCES:
        files += sorted(p for p in (ROOT / folder).rglob("*.py") if ".venv" not in p.parts)
    return files


def test_no_module_but_rundir_spells_a_run_file_name():
    names = set(rundir.FILES)
    found = []
    for path in _sources():
        if path == OWNER:
            continue
        for line, text in _code_strings(path):
            if any(text == n or text.endswith(("/" + n, " " + n)) for n in names) or text.startswith(rundir.SEED_PREFIX):
                found.append(f"{path.relative_to(ROOT)}:{line}: {text!r}")
    assert not found, "run file names outside icrl_bench/rundir.py:\n" + "\n".join(found)


def test_the_grep_sees_a_spelled_name(tmp_path):
    """The check above fails on a module that spells one (so it is not vacuous)."""
    bad = tmp_path / "bad.py"
    bad.write_text('"""A docstring may say metrics.json."""\nPATH = "metrics.json"\nSEED = f"seed_{1}"\n')
    assert [t for _, t in _code_strings(bad)] == ["metrics.json", "seed_"]


def test_experiment_modules_stay_readable():
    """No module of the experiment layer (the harness, the report, the suites) over 400 lines."""
    long = [f"{p.relative_to(ROOT)}: {n}" for p in sorted((ROOT / "icrl_bench").rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > 400]
    assert not long, long
