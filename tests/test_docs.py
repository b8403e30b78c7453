"""The READMEs stay true to the repo: links resolve, the variant table's diff counts are the real ones."""

from __future__ import annotations

import ast
import io
import re
import subprocess
import tokenize

import pytest

from tests.helpers import ROOT

DOCS = ["README.md", "benchmarks/README.md", "experiments/README.md",
        *sorted(str(p.relative_to(ROOT)) for p in [*(ROOT / "docs").glob("*.md"),
                                                   *(ROOT / "docs").glob("reports/*.md")])]


def anchor(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@pytest.mark.parametrize("doc", DOCS)
def test_links_resolve(doc):
    path = ROOT / doc
    text = path.read_text()
    anchors = {anchor(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if target.startswith(("http://", "https://")):
            continue
        file, _, fragment = target.partition("#")
        if file:
            assert (path.parent / file).exists(), f"{doc}: broken link {target}"
        if fragment:
            there = anchors if not file else {anchor(h) for h in re.findall(
                r"^#+ (.+)$", (path.parent / file).read_text(), flags=re.M)} if file.endswith(".md") else None
            assert there is None or fragment in there, f"{doc}: no heading for {target}"


@pytest.mark.parametrize("doc", DOCS)
def test_every_artifact_a_doc_names_by_path_exists(doc):
    """A results file, log, plot or GIF named as a path (`dir/file.ext`) is in the repository: beside the doc, or
    from its root. Placeholders (`<run>/...`) and the folders a user's own run writes (runs/, sweeps/) are left out."""
    path = ROOT / doc
    named = set(re.findall(r"`([^`\s<>*{}]+/[^`\s<>*{}]+\.(?:json|csv|md|png|gif|log|sh))`", path.read_text()))
    missing = sorted(name for name in named if not name.startswith(("runs/", "sweeps/", "output/", "~", "/"))
                     and not (path.parent / name).exists() and not (ROOT / name).exists())
    assert not missing, f"{doc} names files that are not in the repository: {missing}"


CITED_PATH = re.compile(r"(?<![\w./-])((?:algos|benchmarks|docs|experiments|scripts|tests)/[\w./<>{}*-]*[\w/])")


def cited_paths(source: str) -> set[str]:
    """The repository paths a Python source cites in its strings (docstrings, field docstrings, error messages) and
    comments (`docs/x.md`, `scripts/y.py`), placeholders (`<run>`, `{name}`, `*`) left out."""
    texts = [node.value for node in ast.walk(ast.parse(source))
             if isinstance(node, ast.Constant) and isinstance(node.value, str)]
    texts += [tok.string for tok in tokenize.generate_tokens(io.StringIO(source).readline)
              if tok.type == tokenize.COMMENT]
    return {path.rstrip(".") for text in texts for path in CITED_PATH.findall(text)
            if not any(mark in path for mark in "<>{}*")}


def test_cited_paths_finds_the_paths_in_strings_and_comments():
    source = ('"""Measured by benchmarks/loop_profile.py\'s run (docs/measurements.md)."""\n'
              'def f(name):\n    """See scripts/render.py, <run>/eval.csv and docs/{name}.md."""\n'
              '    x = 1  # in experiments/README.md.\n'
              '    return f"use algos/dqn_atari.py, not algos/{name}.py" + "mydocs/x.md"\n')
    assert cited_paths(source) == {"benchmarks/loop_profile.py", "docs/measurements.md", "scripts/render.py",
                                   "experiments/README.md", "algos/dqn_atari.py"}


@pytest.mark.parametrize("module", sorted(str(p.relative_to(ROOT)) for p in (ROOT / "dqn_core").rglob("*.py")))
def test_every_path_dqn_core_cites_exists(module):
    """A path that a docstring, message or comment of `dqn_core` cites (a script, a results file, a docs page) is in
    the repository, so that a moved or renamed file cannot leave a stale citation behind."""
    missing = sorted(path for path in cited_paths((ROOT / module).read_text()) if not (ROOT / path).exists())
    assert not missing, f"{module} cites paths that are not in the repository: {missing}"


def outside_code_fences(text: str) -> list[str]:
    """The lines of a Markdown text that are not inside a ``` fence (the fence lines left out)."""
    lines, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced:
            lines.append(line)
    assert not fenced, "a ``` fence is never closed"
    return lines


@pytest.mark.parametrize("doc", DOCS)
def test_headings_render_as_intended(doc):
    """One top-level heading per page, and no printed output outside a fence: a `# ...` line of a program's
    output would render as a heading."""
    lines = outside_code_fences((ROOT / doc).read_text())
    titles = [line for line in lines if re.match(r"# ", line)]
    assert len(titles) == 1, f"{doc}: top-level headings {titles} (one title; printed output belongs in a fence)"
    stray = [line for line in lines if line.startswith("#") and not re.match(r"#{1,4} \S", line)]
    assert not stray, f"{doc}: lines that render as headings by accident: {stray}"


def test_variant_table_states_the_real_diff_sizes():
    rows = re.findall(r"^\| `(\w+)\.py` \| (\d+) \|", (ROOT / "README.md").read_text(), flags=re.M)
    assert len(rows) >= 4
    for variant, stated in rows:
        base = "dqn_cartpole" if variant.endswith("cartpole") else "dqn_atari"
        diff = subprocess.run(["diff", f"algos/{base}.py", f"algos/{variant}.py"], cwd=ROOT, capture_output=True,
                              text=True).stdout
        changed = sum(line.startswith(("<", ">")) for line in diff.splitlines())
        assert changed == int(stated), f"{variant}: the README says {stated} changed lines, diff counts {changed}"


def test_quick_start_is_two_commands_and_ci_runs_the_second():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"^## Quick start\n\n```\n(.*?)```", text, flags=re.M | re.S)
    assert block, "a fenced block right under '## Quick start'"
    commands = block.group(1).strip().splitlines()
    assert len(commands) == 2 and commands[1].endswith("python -m pytest -q")
    assert "python -m pytest -q" in (ROOT / ".ci" / "run").read_text()
