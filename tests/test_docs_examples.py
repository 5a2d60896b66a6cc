"""Every example of README.md and docs/ runs, and shows what it prints.

The fenced blocks of each page are run in order in one fresh folder per page (a
block may use what an earlier block of its page wrote), as a user who copies them
from the top would run them:

- ``console``: each ``$ `` line is a command (a line ending in ``\\`` continues it)
  run by bash; the lines up to the next command are its expected output (stdout and
  stderr in one stream, as a terminal shows them). An output line ``...``
  stands for any number of lines, and ``...`` inside a line for any text; trailing
  spaces are ignored. A command must exit 0 unless a ``<!-- exit: N -->`` marker says
  otherwise.
- ``sh`` / ``bash``: run as one bash script (``set -euo pipefail``); must exit 0.
- ``python``: run as a script with this interpreter; must exit 0.
- ``pycon``: a doctest (``...`` as above, whitespace normalised).
- ``toml``: written to the file a ``<!-- file: NAME -->`` marker names, for the
  blocks after it.

Markers are HTML comments on the lines just before a block (invisible on the page):
``<!-- not-run: REASON -->`` leaves a block out, with the reason. A block of one of
these languages with neither a way to run it nor a marker fails the test, so no
example is skipped silently. Other languages (``text``) are shown, not run.

The folder has ``studies/`` of the checkout beside it (the examples that run a
study spec). The FMUs come from the suite's build cache, built before the first example.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
RUNNABLE = {"console", "sh", "bash", "python", "pycon", "toml"}
_FENCE = re.compile(r"^(?P<indent> *)(?P<fence>```+)(?P<lang>[\w-]*)[^\n]*$")
_MARKER = re.compile(r"^\s*<!--\s*(?P<key>not-run|file|exit):\s*(?P<value>.*?)\s*-->\s*$")
#: A single command may take this long (``flexlink paper`` is the slowest example).
TIMEOUT = 600


@dataclass
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    markers: dict[str, str] = field(default_factory=dict)

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks_of(page: Path) -> list[Block]:
    """The fenced blocks of a page with the markers just before each."""
    lines = page.read_text(encoding="utf-8").splitlines()
    found, i = [], 0
    while i < len(lines):
        opening = _FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        indent, fence = opening["indent"], opening["fence"]
        markers, j = {}, i - 1
        while j >= 0 and (m := _MARKER.match(lines[j])):
            markers[m["key"]] = m["value"]
            j -= 1
        body, k = [], i + 1
        while k < len(lines) and lines[k].strip() != fence:
            body.append(lines[k][len(indent):])
            k += 1
        found.append(Block(page, i + 1, opening["lang"], "\n".join(body) + "\n", markers))
        i = k + 1
    return found


def _line_pattern(expected: str) -> re.Pattern:
    return re.compile(".*".join(re.escape(part) for part in expected.split("...")))


def output_matches(expected: list[str], actual: list[str]) -> bool:
    """Whether ``actual`` lines fit ``expected`` (``...`` lines skip any number)."""
    expected = [e.rstrip() for e in expected]
    actual = [a.rstrip() for a in actual]
    while expected and not expected[-1]:
        expected.pop()
    while actual and not actual[-1]:
        actual.pop()

    def fits(e: int, a: int) -> bool:
        if e == len(expected):
            return a == len(actual)
        if expected[e] == "...":
            return any(fits(e + 1, b) for b in range(a, len(actual) + 1))
        return (a < len(actual) and _line_pattern(expected[e]).fullmatch(actual[a]) is not None
                and fits(e + 1, a + 1))

    return fits(0, 0)


def console_commands(text: str) -> list[tuple[str, list[str]]]:
    """``(command, expected output lines)`` of a console block."""
    commands: list[tuple[str, list[str]]] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if not lines[i].startswith("$ "):
            if commands:
                commands[-1][1].append(lines[i])
            elif lines[i].strip():
                raise AssertionError(f"output before the first command: {lines[i]!r}")
            i += 1
            continue
        command = lines[i][2:]
        while command.endswith("\\") and i + 1 < len(lines):
            i += 1
            command = command[:-1] + " " + lines[i].strip()
        commands.append((command, []))
        i += 1
    return commands


def _environment(fmu_cache: Path) -> dict[str, str]:
    bin_dir = str(Path(sys.executable).parent)
    return {**os.environ, "FLEXLINK_CACHE": str(fmu_cache), "COLUMNS": "100",
            "PATH": bin_dir + os.pathsep + os.environ.get("PATH", ""),
            "PYTHONUNBUFFERED": "1"}


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=TIMEOUT)


def run_block(block: Block, cwd: Path, env: dict[str, str]) -> None:
    """Run one block; an assertion names the block, the command and what differed."""
    if block.lang == "toml":
        (cwd / block.markers["file"]).write_text(block.text, encoding="utf-8")
    elif block.lang in ("sh", "bash"):
        done = _run(["bash", "-euo", "pipefail", "-c", block.text], cwd, env)
        assert done.returncode == 0, f"{block.where}: exit {done.returncode}\n{done.stdout}"
    elif block.lang == "python":
        done = _run([sys.executable, "-c", block.text], cwd, env)
        assert done.returncode == 0, f"{block.where}: exit {done.returncode}\n{done.stdout}"
    elif block.lang == "pycon":
        _run_doctest(block, cwd, env)
    elif block.lang == "console":
        expected_exit = int(block.markers.get("exit", "0"))
        for command, expected in console_commands(block.text):
            # stdout and stderr in one stream, interleaved as a terminal shows them (the
            # commands print progress and errors on stderr, results on stdout)
            done = _run(["bash", "-o", "pipefail", "-c", command], cwd, env)
            assert done.returncode == expected_exit, (
                f"{block.where}: `{command}` exited {done.returncode}, the page says "
                f"{expected_exit}\n{done.stdout}")
            assert output_matches(expected, done.stdout.splitlines()), (
                f"{block.where}: `{command}` printed\n{done.stdout}\nthe page shows\n"
                + "\n".join(expected))


#: Runs a doctest (the block's text on stdin) in its own interpreter, in the page's
#: folder and environment like the other blocks.
_DOCTEST = """
import doctest, sys
text = sys.stdin.read()
test = doctest.DocTestParser().get_doctest(text, {}, sys.argv[1], sys.argv[1], 0)
runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
runner.run(test)
sys.exit(1 if runner.failures else 0)
"""


def _run_doctest(block: Block, cwd: Path, env: dict[str, str]) -> None:
    done = subprocess.run([sys.executable, "-c", _DOCTEST, block.where], input=block.text,
                          cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, timeout=TIMEOUT)
    assert done.returncode == 0, f"{block.where}: the session differs\n{done.stdout}"


def _page_id(page: Path) -> str:
    return str(page.relative_to(ROOT))


# ------------------------------------------------------------------- the harness


def test_output_matching_follows_the_rules():
    assert output_matches(["a", "...", "d"], ["a", "b", "c", "d"])
    assert output_matches(["a", "...", "d"], ["a", "d"])
    assert output_matches(["wall time ... s"], ["wall time   1.09 s"])
    assert not output_matches(["a", "d"], ["a", "b", "d"])  # no silent skipping
    assert not output_matches(["a"], ["a", "b"])  # the whole output, or a final ...
    assert output_matches(["a", "..."], ["a", "b"])
    assert not output_matches(["2.739 s"], ["2.740 s"])


def test_console_blocks_split_into_commands_and_output():
    text = "$ flexlink a \\\n    --b 1\nout 1\n\n$ flexlink c\nout 2\n"
    assert console_commands(text) == [("flexlink a  --b 1", ["out 1", ""]),
                                      ("flexlink c", ["out 2"])]


def test_markers_are_read_from_the_lines_before_a_block(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("text\n<!-- file: a.toml -->\n```toml\nx = 1\n```\n"
                    "<!-- not-run: needs a display -->\n```sh\nflexlink view runs/latest\n```\n")
    first, second = blocks_of(page)
    assert (first.lang, first.markers, first.text, first.line) == (
        "toml", {"file": "a.toml"}, "x = 1\n", 3)
    assert second.markers == {"not-run": "needs a display"}


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_every_runnable_block_is_run_or_marked(page):
    problems = []
    for block in blocks_of(page):
        if not block.lang:
            problems.append(f"{block.where}: a block without a language")
        elif block.lang in RUNNABLE and "not-run" in block.markers:
            if not block.markers["not-run"]:
                problems.append(f"{block.where}: not-run without a reason")
        elif block.lang == "toml" and "file" not in block.markers:
            problems.append(f"{block.where}: a toml block needs <!-- file: NAME --> or not-run")
        elif block.lang == "console" and not block.text.startswith("$ "):
            problems.append(f"{block.where}: a console block starts with a `$ ` command")
    assert not problems, "\n".join(problems)


def test_the_readme_is_short_and_opens_with_the_two_set_up_commands():
    readme = ROOT / "README.md"
    assert len(readme.read_text(encoding="utf-8").splitlines()) <= 200
    first = blocks_of(readme)[0]
    install, tests = first.text.splitlines()
    assert first.line <= 5 and first.lang == "sh"
    assert "pip install -e . " in install and install.endswith("&& flexlink cosim run")
    assert "pip install -e '.[test]'" in tests and tests.endswith("&& python -m pytest -q")


# ------------------------------------------------------------------- the examples


@pytest.mark.parametrize("page", [p for p in PAGES
                                  if any(b.lang in RUNNABLE and "not-run" not in b.markers
                                         for b in blocks_of(p))], ids=_page_id)
def test_the_examples_of_a_page_run_as_shown(page, fmu_cache, all_fmus, tmp_path):
    # all_fmus: built before the first example, so that no example's output holds the
    # first-use build lines (a page that shows them uses a cache of its own)
    (tmp_path / "studies").symlink_to(ROOT / "studies")
    env = _environment(fmu_cache)
    for block in blocks_of(page):
        if block.lang in RUNNABLE and "not-run" not in block.markers:
            run_block(block, tmp_path, env)
