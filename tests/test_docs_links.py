"""Every repository file that the docs and the library's docstrings and comments point to exists.

Checked: markdown links ``[text](path)`` in README.md and docs/**/*.md (relative to the markdown file, as a
renderer resolves them), and, there and in the Python files of memrl_trl/, benchmarks/, experiments/ and
examples/, every path that starts with one of the repository's top-level folders and ends in a file extension,
e.g. ``docs/usage.md``, ``conf/inner/adam.yaml``, ``python benchmarks/throughput.py`` (relative to the
repository root, where the commands run; the file's own folder is tried second). A ``*`` in such a path must
match at least one file. In memrl_trl/ a bare markdown name (``README.md``) must exist too. Paths with
placeholders (``conf/<group>/<option>.yaml``), run outputs (``checkpoints/last.pt``) and URLs are not file
references and are left alone.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOP = ("docs", "conf", "benchmarks", "experiments", "examples", "tests", "notebooks", "memrl_trl")
EXT = ("md", "py", "yaml", "yml", "json", "png", "ipynb", "toml", "txt", "csv", "cfg")
#: a path under a top-level folder with an extension, not part of a longer path, URL or placeholder
PATH = re.compile(rf"(?<![\w./<{{$-])((?:{'|'.join(TOP)})/[\w./*-]*\.(?:{'|'.join(EXT)}))(?![\w/<{{-])")
#: a markdown link target: ](target) or ](target "title")
LINK = re.compile(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
TOP_FILES = re.compile(r"(?<![\w./-])(README\.md|LICENSE|pyproject\.toml|setup\.py|train\.py|Makefile)(?![\w.]*/)")
#: a bare markdown file name (``NOTES.md``): in the library's sources it must be a file of the repository too
BARE_MD = re.compile(r"(?<![\w./-])([\w-]+\.md)\b")

MARKDOWN = sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")])
LIBRARY = sorted((ROOT / "memrl_trl").rglob("*.py"))
SCRIPTS = sorted(p for d in ("benchmarks", "experiments", "examples") for p in (ROOT / d).rglob("*.py"))


def _exists(ref: str, bases: list[Path]) -> bool:
    for base in bases:
        if "*" in ref:
            if any(base.glob(ref)):
                return True
        elif (base / ref).exists():
            return True
    return False


def broken_references(text: str, here: Path, markdown: bool) -> list[str]:
    """The file references in ``text`` (from the file at ``here``) that do not resolve to a file of the checkout."""
    broken = []
    if markdown:
        for target in LINK.findall(text):
            path = target.split("#", 1)[0]
            if not path or re.match(r"^[a-z][a-z0-9+.-]*:", path):          # an anchor, or http:, mailto:, ...
                continue
            if not _exists(path, [here.parent]):
                broken.append(target)
    for ref in [*PATH.findall(text), *TOP_FILES.findall(text)]:
        if not _exists(ref, [ROOT, here.parent]):
            broken.append(ref)
    return broken


@pytest.mark.parametrize("path", MARKDOWN, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_markdown_links_and_paths_exist(path):
    assert broken_references(path.read_text(), path, markdown=True) == []


def test_docstrings_and_comments_of_the_library_and_scripts_cite_existing_files():
    broken = {p.relative_to(ROOT).as_posix(): refs for p in LIBRARY + SCRIPTS
              if (refs := broken_references(p.read_text(), p, markdown=False))}
    for p in LIBRARY:
        bare = [m for m in BARE_MD.findall(p.read_text()) if not _exists(m, [ROOT, p.parent, ROOT / "docs"])]
        if bare:
            broken.setdefault(p.relative_to(ROOT).as_posix(), []).extend(bare)
    assert broken == {}


def test_the_checker_finds_a_missing_file_and_ignores_what_is_not_a_reference(tmp_path):
    text = ("See [the guide](task_families.md), [results](results/README.md#grid), [gone](nothing_here.md), "
            "[site](https://example.org/x.md) and [top](#top). Run `python benchmarks/throughput.py` or "
            "`python benchmarks/no_such_bench.py`; presets are conf/experiment/<name>.yaml, the groups "
            "conf/inner/*.yaml and conf/nosuchgroup/*.yaml; a run writes checkpoints/last.pt and "
            "outputs/x/summary.json; the package is memrl_trl/cli.py, the license LICENSE.")
    assert broken_references(text, ROOT / "docs" / "x.md", markdown=True) == [
        "nothing_here.md", "benchmarks/no_such_bench.py", "conf/nosuchgroup/*.yaml"]
    assert broken_references("a comment citing docs/nowhere.md.", ROOT / "memrl_trl" / "x.py",
                             markdown=False) == ["docs/nowhere.md"]
