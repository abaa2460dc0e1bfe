"""The docstring examples (``>>>``) of every memrl_trl module run and print what they show."""

import doctest
import importlib
from pathlib import Path

import pytest

import memrl_trl

PACKAGE = Path(memrl_trl.__file__).parent


def _modules_with_examples() -> list[str]:
    """Dotted names of the package's modules whose source holds a ``>>>`` example (``__main__`` never imported)."""
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.stem == "__main__" or ">>>" not in path.read_text(encoding="utf-8"):
            continue
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


MODULES = _modules_with_examples()


def test_the_examples_are_found():
    # a handful of modules document themselves with examples; finding none would mean the search is broken
    assert "memrl_trl.objectives.weights" in MODULES and "memrl_trl.modules.policy" in MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS, report=False)
    # the failing examples, with expected and actual output, are printed above (captured by pytest)
    assert result.failed == 0, f"{result.failed} of {result.attempted} docstring examples of {name} failed"


@pytest.mark.slow
def test_the_readmes_python_example_runs(tmp_path, monkeypatch):
    """README.md's Python quickstart, run as written (in a scratch folder: it writes runs/api_example)."""
    readme = (PACKAGE.parent / "README.md").read_text(encoding="utf-8")
    blocks = readme.split("```python\n")[1:]
    assert blocks, "README.md has no Python example"
    monkeypatch.chdir(tmp_path)
    for block in blocks:
        exec(compile(block.split("```")[0], "README.md", "exec"), {})
    summary = (tmp_path / "runs" / "api_example" / "summary.json")
    assert summary.is_file()
