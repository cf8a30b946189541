"""The documentation's promises, checked without a network, a server or a model.

- Every relative link and every repository path cited in backticks in the README, the pages under docs/,
  the model cards and the benchmark results' index exists (and a link's #anchor names a heading).
- Every file in benchmarks/results/ has a row in that index, every row's file exists, and its date is the
  one in its name; docs/ holds no machine-written JSON.
- Every `wavediff ...` command line in the README names only subcommands and flags the CLI has.
- The README stays short enough to read in five minutes.
"""

from __future__ import annotations

import re
import shlex
import unicodedata
from functools import cache
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
README_MAX_LINES = 230

# A backticked token is taken for a repository path when it starts with one of these folders (or is one
# of the root files); anything else in backticks (file names of the user's, URLs, identifiers) is not.
TOP_DIRS = ("benchmarks", "client", "docker", "docs", "models", "scripts", "server", "tests", "wavediff",
            "worker", ".ci")
ROOT_FILES = ("Makefile", "README.md", "pyproject.toml")
# Paths that exist only once a documented set-up step has made them.
MADE_BY_SETUP = ("server/static/vendor",)  # make ui (scripts/build_ui.sh)
# The installed names (pyproject's package-dir): `wavediff/server/...` is the checkout's `server/...`.
INSTALLED = {f"wavediff/{pkg}": pkg for pkg in ("client", "models", "server", "worker")}
PLACEHOLDER = re.compile(r"[*?{}<>$…]|\.\.\.|\bDATE\b")
OUTPUT_FLAGS = ("--out", "-o")

FENCE = re.compile(r"^[ \t]*(`{3,}|~{3,})[^\n]*\n(.*?)^[ \t]*\1[ \t]*$", re.M | re.S)
INLINE = re.compile(r"(?<!`)(`+)(?!`)(.+?)(?<!`)\1(?!`)", re.S)
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)


def doc_files() -> list[Path]:
    files = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")),
             *sorted((REPO / "models" / "weights").glob("*/README.md")), RESULTS / "README.md"]
    return [f for f in files if f.is_file()]


def rel(path: Path) -> str:
    return path.relative_to(REPO).as_posix()


def fenced_blocks(text: str) -> list[str]:
    return [m.group(2) for m in FENCE.finditer(text)]


def without_fences(text: str) -> str:
    return FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)


def inline_spans(text: str) -> list[str]:
    """Inline code spans outside fenced blocks (a span may wrap across lines, never across a paragraph)."""
    return [m.group(2) for m in INLINE.finditer(without_fences(text)) if "\n\n" not in m.group(2)]


def prose(text: str) -> str:
    """The text with its code (fenced and inline) blanked out, so that links are found only in prose."""
    return INLINE.sub(" ", without_fences(text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, letters, digits, '_', '-' and spaces kept, spaces → '-'."""
    heading = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).strip().lower()
    kept = [c for c in heading if c in " -_" or unicodedata.category(c)[0] in "LM"
            or unicodedata.category(c) == "Nd"]
    return "".join(kept).replace(" ", "-")


@cache
def anchors(path: Path) -> frozenset[str]:
    seen: dict[str, int] = {}
    out = set()
    for m in HEADING.finditer(without_fences(path.read_text())):
        base = slug(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return frozenset(out)


def tokens(code: str) -> list[str]:
    code = code.replace("\\|", "|").replace("\\\n", " ")
    return re.split(r"[\s|\[\]()`,;\"']+", code)


def output_paths() -> set[str]:
    """Paths that a documented command creates (an `--out` target anywhere in the docs)."""
    made = set()
    for f in doc_files():
        text = f.read_text()
        for code in [*fenced_blocks(text), *inline_spans(text)]:
            toks = [t for t in tokens(code) if t]
            made.update(b.rstrip("/") for a, b in zip(toks, toks[1:], strict=False) if a in OUTPUT_FLAGS)
    return made


def cited_paths(text: str) -> set[str]:
    """Repository paths named in the text's code (inline spans and fenced blocks)."""
    found = set()
    for code in [*fenced_blocks(text), *inline_spans(text)]:
        for tok in tokens(code):
            tok = tok.strip(".:").split("::")[0].split("#")[0]
            tok = re.sub(r":\d+$", "", tok)
            top = tok.split("/")[0]
            if not ((top in TOP_DIRS and "/" in tok) or tok in ROOT_FILES) or PLACEHOLDER.search(tok):
                continue
            found.add(tok.rstrip("/"))
    return found


def broken_paths(doc: Path) -> list[str]:
    made = output_paths()
    bad = []
    for path in sorted(cited_paths(doc.read_text())):
        if (path in made and not path.startswith("models/weights/")) or path.startswith(MADE_BY_SETUP):
            continue
        top2 = "/".join(path.split("/")[:2])
        in_checkout = INSTALLED[top2] + path[len(top2):] if top2 in INSTALLED else path
        if not (REPO / in_checkout).exists():
            bad.append(path)
    return bad


def broken_links(doc: Path) -> list[str]:
    bad = []
    for m in LINK.finditer(prose(doc.read_text())):
        target = m.group(1)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
            continue
        path_part, _, fragment = target.partition("#")
        dest = (doc.parent / path_part).resolve() if path_part else doc
        if not dest.exists():
            bad.append(target)
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            bad.append(f"{target} (no such heading)")
    return bad


@pytest.mark.parametrize("doc", doc_files(), ids=rel)
def test_every_relative_link_resolves(doc: Path) -> None:
    assert broken_links(doc) == [], f"{rel(doc)} links to what does not exist"


@pytest.mark.parametrize("doc", doc_files(), ids=rel)
def test_every_cited_repository_path_exists(doc: Path) -> None:
    assert broken_paths(doc) == [], f"{rel(doc)} cites paths that do not exist"


def test_the_checks_catch_a_missing_path_and_a_bad_link(tmp_path: Path) -> None:
    doc = tmp_path / "page.md"
    doc.write_text("# Title\n\nSee `benchmarks/no_such_script.py --json x` and [here](nowhere.md),\n"
                   "[there](#no-heading) and [ok](#title).\n\n```bash\n.venv/bin/python docs/gone.json\n```\n")
    assert cited_paths(doc.read_text()) == {"benchmarks/no_such_script.py", "docs/gone.json"}
    assert broken_links(doc) == ["nowhere.md", "#no-heading (no such heading)"]
    assert slug("Speed at 256³ on 2 CPU cores") == "speed-at-256-on-2-cpu-cores"
    assert slug("The worst chair: what is left is the detail predictor's (2026-12-22)") == \
        "the-worst-chair-what-is-left-is-the-detail-predictors-2026-12-22"


# ---- benchmarks/results/ and its index ----

def index_rows() -> list[list[str]]:
    rows = []
    for line in (RESULTS / "README.md").read_text().splitlines():
        if line.startswith("| [`"):
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]])
    return rows


def test_every_result_file_is_in_the_index_and_every_row_names_a_file() -> None:
    rows = index_rows()
    named = [re.match(r"\[`([^`]+)`\]\(([^)]+)\)", r[0]) for r in rows]
    assert all(named), "each row starts with [`file`](file)"
    names = [m.group(1) for m in named if m]
    assert all(m.group(1) == m.group(2) for m in named if m)
    assert len(names) == len(set(names)), "a file has two rows"
    on_disk = {p.name for p in RESULTS.iterdir() if p.name != "README.md"}
    assert set(names) - on_disk == set(), "rows whose file is missing"
    assert on_disk - set(names) == set(), "files in benchmarks/results/ without a row in its README"


def test_each_row_gives_command_machine_and_the_date_of_its_name() -> None:
    for row in index_rows():
        name = row[0].split("`")[1]
        m = re.fullmatch(r"([a-z0-9_]+?)_(\d{4}-\d{2}-\d{2})(_[a-z0-9_]+)?\.json", name)
        assert m, f"{name}: not <benchmark>_<YYYY-MM-DD>[_<variant>].json"
        assert (REPO / "benchmarks" / f"{m.group(1)}.py").is_file(), f"{name}: no benchmarks/{m.group(1)}.py"
        command, machine, date = row[1], row[2], row[3]
        assert f"benchmarks/{m.group(1)}.py" in command or command.startswith("the same"), name
        assert machine.startswith(("Intel", "AMD EPYC")), name
        assert date == m.group(2), name


def test_docs_hold_pages_and_figures_not_results() -> None:
    assert sorted(p.name for p in (REPO / "docs").glob("*.json")) == []


# ---- the README's wavediff command lines against the CLI ----

@cache
def cli() -> Any:
    typer = pytest.importorskip("typer")
    from wavediff.cli import app

    return typer.main.get_command(app)


def option_names(command: Any) -> set[str]:
    names = {"--help"}
    for param in command.params:
        names.update(o for o in [*getattr(param, "opts", ()), *getattr(param, "secondary_opts", ())]
                     if o.startswith("-"))
    return names


def check_command_line(toks: list[str]) -> list[str]:
    """Problems with one `wavediff ...` line: unknown subcommands, or flags the reached command lacks.
    A token `a|b|c` in a subcommand's place stands for each alternative."""
    problems: list[str] = []
    leaves = [(cli(), "wavediff")]
    i = 1
    while i < len(toks) and not toks[i].startswith("-") and all(hasattr(c, "commands") for c, _ in leaves):
        nxt = []
        for command, path in leaves:
            for name in toks[i].split("|"):
                if name in command.commands:
                    nxt.append((command.commands[name], f"{path} {name}"))
                else:
                    problems.append(f"{path}: no subcommand {name!r}")
        if not nxt:
            return problems
        leaves, i = nxt, i + 1
    for tok in toks[i:]:
        if tok == "--":
            break
        if not tok.startswith("-") or re.fullmatch(r"-[\d.]+", tok) or tok == "-":
            continue
        flag = tok.split("=", 1)[0]
        for command, path in leaves:
            if flag not in option_names(command):
                problems.append(f"{path}: no option {flag}")
    return problems


def command_lines(markdown: str) -> list[list[str]]:
    """Every `wavediff ...` invocation in the fenced blocks and inline code spans of a markdown text."""
    lines: list[list[str]] = []
    for block in fenced_blocks(markdown):
        for line in block.replace("\\\n", " ").splitlines():
            try:
                toks = shlex.split(line, comments=True)
            except ValueError:
                continue
            segment: list[str] = []
            for tok in [*toks, ";"]:
                if tok in ("&&", "||", "|", ";"):
                    if segment and segment[0].split("/")[-1] == "wavediff":
                        lines.append(segment)
                    segment = []
                else:
                    segment.append(tok)
    for span in inline_spans(markdown):
        if span.startswith("wavediff "):
            text = span.replace("\\|", "|").replace("[", " ").replace("]", " ").replace("\n", " ")
            lines.append([t for t in text.split() if t])
    return lines


def test_the_readme_names_only_subcommands_and_flags_the_cli_has() -> None:
    lines = command_lines((REPO / "README.md").read_text())
    assert len(lines) >= 10, "the README's command lines were not found"
    problems = [f"{' '.join(toks)}: {p}" for toks in lines for p in check_command_line(toks)]
    assert problems == []


def test_the_command_check_catches_a_bogus_flag_and_subcommand() -> None:
    text = ("```bash\nwavediff generate -n 2 --no-such-flag 3 --out x/   # a comment --also-not-checked\n"
            "wavediff frobnicate --out y\n```\n\n"
            "| `wavediff evaluate generation\\|inversion\\|nope --json J` | x |\n")
    lines = command_lines(text)
    assert [t[:2] for t in lines] == [["wavediff", "generate"], ["wavediff", "frobnicate"],
                                      ["wavediff", "evaluate"]]
    assert check_command_line(lines[0]) == ["wavediff generate: no option --no-such-flag"]
    assert check_command_line(lines[1]) == ["wavediff: no subcommand 'frobnicate'"]
    assert check_command_line(lines[2]) == ["wavediff evaluate: no subcommand 'nope'"]
    assert check_command_line(["wavediff", "generate", "-n", "2", "--out", "o/", "--steps=20"]) == []


def test_the_readme_is_short() -> None:
    n = len((REPO / "README.md").read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; details belong in docs/ (the table at its end)"
