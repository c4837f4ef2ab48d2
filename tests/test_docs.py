"""README and docs stay true to the repository: every relative link (and image) points at a file
that exists, every heading it names exists, and every `xskill` command README shows is a real
command whose options its `--help` lists."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from xskill.cli import app

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]

FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.M | re.S)
CODE_SPAN = re.compile(r"(`+)(?!`).*?(?<!`)\1(?!`)", re.S)
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.M)
HTML_LINK = re.compile(r"<(?:a|img)\b[^>]*?\b(?:href|src)=\"([^\"]+)\"", re.I)
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # http:, https:, mailto:, ...


def prose(text: str) -> str:
    """The page without code blocks and code spans, where brackets are not links."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def links(text: str) -> list[str]:
    body = prose(text)
    return [m.group(1) for pattern in (INLINE_LINK, REFERENCE_LINK, HTML_LINK) for m in pattern.finditer(body)]


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup dropped, lower case, punctuation removed, spaces -> '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    found = set()
    for line in FENCE.sub("", page.read_text()).splitlines():
        heading = re.match(r"^\s{0,3}#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not heading:
            continue
        base = slug(heading.group(1))
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def broken_links(page: Path) -> list[str]:
    problems = []
    for target in links(page.read_text()):
        if not target or EXTERNAL.match(target):
            continue
        path, _, fragment = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            problems.append(f"{target}: no such file {shown(resolved)}")
        elif fragment and resolved.suffix == ".md" and fragment.lower() not in anchors(resolved):
            problems.append(f"{target}: no heading '#{fragment}' in {shown(resolved)}")
    return problems


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page: Path):
    assert broken_links(page) == [], f"broken links in {page.relative_to(ROOT)}"


def test_a_broken_link_is_caught(tmp_path: Path):
    (tmp_path / "there.md").write_text("# A heading\n")
    page = tmp_path / "page.md"
    page.write_text("[ok](there.md#a-heading) [web](https://example.org) [here](#top)\n\n# Top\n\n"
                    "[gone](missing.md) ![gone too](img/none.png) [bad anchor](there.md#no-such)\n"
                    "`[not a link](nowhere.md)`\n\n```\n[nor this](nowhere.md)\n```\n")
    problems = broken_links(page)
    assert [p.split(":")[0] for p in problems] == ["missing.md", "img/none.png", "there.md#no-such"]


def readme_commands() -> list[list[str]]:
    """Every `xskill ...` invocation in README's code blocks, as words (comments dropped, lines joined)."""
    commands = []
    for block in FENCE.finditer(README.read_text()):
        body = re.sub(r"\\\n\s*", " ", block.group(0))
        for line in body.splitlines()[1:-1]:
            for match in re.finditer(r"(?:^|[\s/])xskill\s+(.*)", line):
                rest = re.split(r"\s#", match.group(1), maxsplit=1)[0]
                try:
                    commands.append(shlex.split(rest))
                except ValueError:
                    commands.append(rest.split())
    return commands


def command_path(words: list[str]) -> tuple[list[str], list[str]]:
    """Split words into the (sub)command path and the options given to it."""
    command = typer.main.get_command(app)
    path = []
    for word in words:
        subcommands = getattr(command, "commands", {})  # a group's commands; none for a command
        if word not in subcommands:
            break
        command = subcommands[word]
        path.append(word)
    options = [w.split("=", 1)[0] for w in words[len(path):] if w.startswith("--") and w != "--"]
    return path, options


def test_readme_shows_commands():
    paths = {tuple(command_path(words)[0]) for words in readme_commands()}
    assert {("run",), ("status",), ("ingest",), ("viz",), ("runs",), ("report",)} <= paths


@pytest.mark.parametrize("words", readme_commands(), ids=lambda w: " ".join(w)[:60])
def test_readme_command_exists(words: list[str]):
    path, options = command_path(words)
    assert path, f"`xskill {' '.join(words)}`: '{words[0] if words else ''}' is not an xskill command"
    result = CliRunner().invoke(app, [*path, "--help"], terminal_width=200)
    assert result.exit_code == 0, result.output
    missing = [option for option in options if not re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])", result.output)]
    assert not missing, f"`xskill {' '.join(path)}` has no option {missing}"
