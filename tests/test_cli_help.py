"""Every ``--help`` page prints its help texts as written (issue 36: ``synth:FAMILY:N`` came out as ``synth👪N``).

Typer's default rich markup rewrites help text: ``:name:`` becomes an emoji and ``[...]`` that looks like a
tag disappears. The CLI sets ``rich_markup_mode=None`` (wavediff/cli/__init__.py); these tests render the help
of every command and group and check that each help text survives verbatim (up to line wrapping), that no
emoji appears, and, on a deliberately broken app, that the check does fail under the markup modes that rewrite.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Iterator
from typing import Any

import pytest
import typer
import typer.main
from typer.testing import CliRunner

import wavediff.cli

# Unicode's emoji blocks and the older symbols rich's emoji table maps names to (©, ®, ™, ↔, ⌚, ▶, ☕, ✅, ⬆,
# 〰, ㊗ ...), with the variation selector and zero-width joiner that compose them. Not U+2190-2193 (the help
# texts' own arrows, e.g. "Mesh → TSDF").
EMOJI = re.compile("[\u00a9\u00ae\u203c\u2049\u2122\u2139\u2194-\u2199\u21a9\u21aa\u231a-\u23ff\u24c2"
                   "\u25aa-\u25fe\u2600-\u27bf\u2934\u2935\u2b00-\u2bff\u3030\u303d\u3297\u3299"
                   "\ufe0f\u200d\U0001f000-\U0001faff]")
BRACKETS = re.compile(r"\[[^\[\]]*\]")  # what rich reads as a markup tag, and typer's own [default: ...]
COLONS = re.compile(r":[^\s:]+:")  # what rich reads as an emoji name
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
LAYOUT = re.compile(r"[\s\u2500-\u257f]+")  # whitespace and box drawing: where a page wraps, not what it says
ENV = {"COLUMNS": "200", "TERMINAL_WIDTH": "200", "NO_COLOR": "1"}
BROKEN = "synth:FAMILY:N[:SEED], or [bold]B[/bold] and [cyan]C[/cyan]"


def _flat(text: str) -> str:
    return LAYOUT.sub("", ANSI.sub("", text))


def _commands(command: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """The command tree (typer vendors its own click, so groups are recognised by their ``commands``)."""
    yield path, command
    for name, sub in sorted(getattr(command, "commands", {}).items()):
        yield from _commands(sub, (*path, name))


def _help_texts(command: Any) -> list[tuple[str, str]]:
    """(where, text) of the command's own help and of each visible parameter's help, as click prints them."""
    texts = []
    if command.help:
        texts.append(("help", inspect.cleandoc(command.help).split("\f")[0]))
    for param in command.params:
        if getattr(param, "help", None) and not getattr(param, "hidden", False):
            texts.append((f"{param.name}", inspect.cleandoc(param.help)))
    return texts


def help_problems(app: typer.Typer) -> tuple[list[str], list[tuple[str, ...]]]:
    """Every way a rendered ``--help`` page of ``app`` differs from its help texts, and the pages rendered."""
    runner = CliRunner()
    problems, pages = [], []
    for path, command in _commands(typer.main.get_command(app)):
        where = " ".join(("wavediff", *path))
        result = runner.invoke(app, [*path, "--help"], env=ENV, color=False)
        pages.append(path)
        if result.exit_code != 0:
            problems.append(f"{where} --help: exit {result.exit_code}: {result.output[-500:]}")
            continue
        page = ANSI.sub("", result.output)
        problems += [f"{where} --help: emoji {ch!r}" for ch in sorted(set(EMOJI.findall(page)))]
        sources = _help_texts(command)
        listed = [sub.get_short_help_str(limit=10**6) for sub in getattr(command, "commands", {}).values()]
        allowed = set("".join([*(text for _, text in sources), *listed]))  # a group's page lists its commands
        problems += [f"{where} --help: {ch!r} (U+{ord(ch):04X}) is in no help text" for ch in sorted(set(page))
                     if ord(ch) > 0x7f and ch not in allowed and not 0x2500 <= ord(ch) <= 0x257f]
        flat = _flat(page)
        for name, text in sources:
            for mark in (*BRACKETS.findall(text), *COLONS.findall(text)):
                if _flat(mark) not in flat:
                    problems.append(f"{where} --help ({name}): {mark!r} is missing")
            if _flat(text) not in flat:
                problems.append(f"{where} --help ({name}): the text is not verbatim: {text!r}")
    return problems, pages


def test_every_help_page_prints_its_help_texts_as_written() -> None:
    problems, pages = help_problems(wavediff.cli.app)
    assert problems == []
    # the walk reached the whole tree: the groups, their commands, and the page of issue 36
    for expected in [(), ("prepare",), ("serve",), ("worker",), ("train",), ("train", "generator"),
                     ("evaluate",), ("evaluate", "novelty")]:
        assert expected in pages
    assert len(pages) >= 20


def test_prepare_help_shows_the_synth_source_literally() -> None:
    result = CliRunner().invoke(wavediff.cli.app, ["prepare", "--help"], env=ENV, color=False)
    assert result.exit_code == 0
    assert "synth:FAMILY:N[:SEED]" in _flat(result.output)
    assert "\N{FAMILY}" not in result.output


def _broken_app(markup_mode: Any) -> typer.Typer:
    app = typer.Typer(rich_markup_mode=markup_mode)

    @app.command()
    def cmd(src: str = typer.Option("x", "--src", help=BROKEN)) -> None:
        """Read :family: from [red]here[/red]."""

    @app.command()
    def other() -> None:
        """A second command, so that the app is a group with a walk below it."""

    return app


@pytest.mark.parametrize("markup_mode", ["rich", "markdown"])
def test_the_check_fails_where_markup_rewrites_help(markup_mode: str) -> None:
    problems, pages = help_problems(_broken_app(markup_mode))
    assert ("cmd",) in pages
    text = "\n".join(problems)
    assert "emoji '\N{FAMILY}'" in text
    assert "':FAMILY:' is missing" in text
    assert "is not verbatim" in text
    if markup_mode == "rich":  # rich drops tags; markdown leaves them but still makes emoji
        assert "'[bold]' is missing" in text and "'[red]' is missing" in text


def test_the_same_strings_survive_without_markup() -> None:
    problems, pages = help_problems(_broken_app(None))
    assert problems == [] and ("cmd",) in pages


def test_synth_names_every_family_and_refuses_others(tmp_path) -> None:
    """``wavediff synth`` lists the families users can ask for, and an unknown one is a usage error, not a
    traceback."""
    from wavediff.models.data.shapes import FAMILIES

    runner = CliRunner()
    page = _flat(runner.invoke(wavediff.cli.app, ["synth", "--help"], env=ENV).output)
    assert all(name in page for name in FAMILIES)
    result = runner.invoke(wavediff.cli.app, ["synth", "submarine", str(tmp_path)], env=ENV)
    assert result.exit_code == 2 and "unknown family" in result.output
