"""The docs stay usable: a short README, links that resolve, and command lines that run as printed.

Every line of a ``bash`` or ``sh`` code block in README.md and docs/*.md is meant to be pasted
into a shell. The ``embody`` commands among them are parsed by the real command line
(``embody.cli.build_parser``, without running anything), and no such line may carry
``[optional]`` brackets, which a shell would take literally.
"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
README_MAX_LINES = 200

FENCE = re.compile(r"^(\s*)(```+|~~~+)\s*([\w+-]*)")
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
SHELLS = {"bash", "sh", "shell"}
COMMAND_SEPARATORS = {"&&", "||", ";", "|"}
# Words that may stand before the command itself: environment assignments and wrappers.
WRAPPERS = {"xvfb-run": {"-a", "--auto-servernum"}, "time": set(), "env": set(), "timeout": set()}


def relative(path: Path) -> str:
    return str(path.relative_to(ROOT))


def code_blocks(path: Path) -> list[tuple[str, int, list[str]]]:
    """Every fenced code block of a page: (language, first line number, lines)."""
    blocks, language, start, lines, fence = [], None, 0, [], None
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        match = FENCE.match(line)
        if fence is None and match:
            fence, language, start, lines = match.group(2), match.group(3).lower(), number + 1, []
        elif fence is not None and line.strip().startswith(fence) and not line.strip()[len(fence) :].strip():
            blocks.append((language, start, lines))
            fence = None
        elif fence is not None:
            lines.append(line)
    assert fence is None, f"{relative(path)}: a code block opened at line {start - 1} is never closed"
    return blocks


def shell_lines(path: Path) -> list[tuple[int, str]]:
    """The lines of the page's bash/sh blocks, (line number, text), continuations joined."""
    found = []
    for language, start, lines in code_blocks(path):
        if language not in SHELLS:
            continue
        pending, first = "", None
        for offset, line in enumerate(lines):
            text = line.strip()
            if not pending and (not text or text.startswith("#")):
                continue
            first = start + offset if not pending else first
            if text.endswith("\\"):
                pending += text[:-1] + " "
                continue
            found.append((first, pending + text))
            pending = ""
        if pending:
            found.append((first, pending))
    return found


def without_quotes_and_comment(line: str) -> str:
    """The line with its quoted strings blanked out and its trailing comment dropped."""
    blanked = re.sub(r"'[^']*'|\"(?:\\.|[^\"\\])*\"", "''", line)
    return re.sub(r"(^|\s)#.*$", "", blanked)


def embody_commands(line: str) -> list[list[str]]:
    """The argument lists of every ``embody`` (or ``python -m embody``) command on a shell line."""
    words = shlex.split(line, comments=True)
    commands, current = [], []
    for word in [*words, ";"]:
        if word in COMMAND_SEPARATORS:
            commands.append(current)
            current = []
        else:
            current.append(word)
    found = []
    for command in commands:
        while command and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", command[0]):
            command = command[1:]  # VAR=value before the command
        while command and Path(command[0]).name in WRAPPERS:
            options = WRAPPERS[Path(command[0]).name]
            command = command[1:]
            while command and (command[0] in options or re.fullmatch(r"\d+[smh]?", command[0])):
                command = command[1:]
        if command and Path(command[0]).name == "embody":
            found.append(command[1:])
        elif len(command) >= 3 and re.fullmatch(r"python3?", command[0]) and command[1:3] == ["-m", "embody"]:
            found.append(command[3:])
    return found


def heading_anchors(path: Path) -> set[str]:
    """GitHub's anchors for a page's headings (lower case, punctuation dropped, spaces to dashes)."""
    anchors, seen = set(), {}
    in_code = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            in_code = not in_code
            continue
        match = None if in_code else re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not match:
            continue
        title = re.sub(r"[`*_]|<[^>]+>", "", match.group(1)).strip().lower()
        title = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", title)
        slug = "".join(c for c in title if c in " -_" or unicodedata.category(c)[0] in "LN").replace(" ", "-")
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f"{slug}-{count}")
    return anchors


def test_readme_is_short():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines; keep it at most {README_MAX_LINES} (details go to docs/)"
    )


def test_readme_opens_with_the_install_and_the_test_command():
    """The first two shell lines: install and open the window; install the test needs and run the
    tests, exactly as .ci/run does (through tools/test.sh)."""
    first = [text for _, text in shell_lines(README)[:2]]
    assert first[0] == "python3 -m pip install -e . && embody", first
    assert first[1] == "bash tools/test.sh", first
    assert "bash tools/test.sh" in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


@pytest.mark.parametrize("page", PAGES, ids=relative)
def test_relative_links_resolve(page):
    broken = []
    text = page.read_text(encoding="utf-8")
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # links inside code blocks are not links
    for target in LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        destination = (page.parent / file_part).resolve() if file_part else page
        if not destination.exists():
            broken.append(f"{target} (no file {destination})")
        elif anchor and destination.suffix == ".md" and anchor not in heading_anchors(destination):
            broken.append(f"{target} (no heading #{anchor} in {relative(destination)})")
    assert not broken, f"{relative(page)}: broken links: {', '.join(broken)}"


@pytest.mark.parametrize("page", PAGES, ids=relative)
def test_runnable_lines_have_no_option_brackets(page):
    """``embody blend [--demo]`` pasted into a shell fails; a runnable line spells out what it runs."""
    bad = [
        f"line {number}: {text}"
        for number, text in shell_lines(page)
        if re.search(r"[\[\]]", without_quotes_and_comment(text)) or "…" in without_quotes_and_comment(text)
    ]
    assert not bad, f"{relative(page)}: brackets or ellipses in runnable lines:\n" + "\n".join(bad)


@pytest.mark.parametrize("page", PAGES, ids=relative)
def test_embody_lines_parse(page):
    """Each ``embody`` line parses as the command line would parse it; no command is the window's."""
    from embody.cli import build_parser

    parser = build_parser()
    failures = []
    for number, text in shell_lines(page):
        for arguments in embody_commands(text):
            window = not arguments or (
                arguments[0].startswith("-") and arguments[0] not in ("-h", "--help", "--version")
            )
            given = ["app", *arguments] if window else arguments
            errors = io.StringIO()
            try:
                with contextlib.redirect_stderr(errors), contextlib.redirect_stdout(io.StringIO()):
                    parser.parse_args(given)
            except SystemExit as stop:
                if stop.code not in (0, None):  # --help and --version exit 0
                    failures.append(f"line {number}: {text}\n    {errors.getvalue().strip()}")
    assert not failures, f"{relative(page)}: lines embody does not accept:\n" + "\n".join(failures)


def test_the_checks_see_what_they_check():
    """The line finder and the command splitter find what the pages hold (a guard against a
    test that passes because it looks at nothing)."""
    lines = [text for page in PAGES for _, text in shell_lines(page)]
    commands = [c for text in lines for c in embody_commands(text)]
    assert len(commands) >= 10, commands
    assert embody_commands("EMBODY_CACHE_DIR=/tmp/x xvfb-run -a embody --time-open") == [["--time-open"]]
    assert embody_commands("python3 -m pip install -e . && embody") == [[]]
    assert embody_commands("python3 -m embody blend --demo -t 0.4 -o a.obj  # a comment") == [
        ["blend", "--demo", "-t", "0.4", "-o", "a.obj"]
    ]
    assert re.search(r"[\[\]]", without_quotes_and_comment("embody build-model [--faces 400]"))
    assert not re.search(r"[\[\]]", without_quotes_and_comment('pip install -e ".[test,evaluate]"'))
