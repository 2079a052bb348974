"""The project stands alone: no tracked file of the code folders cites a document outside
the repository, an issue number, or a commit hash in a comment. Facts the code relies on
are stated in the project's docs (docs/simulation.md, docs/model_core.md) with the
papers and original code as their sources, and comments cite those."""

from __future__ import annotations

import io
import re
import subprocess
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CODE_FOLDERS = ("vgiga", "client", "service", "sim_harness", "proto", "benchmarks", "scripts",
                "tests")
# Spelled in pieces, so that this file does not match itself.
OUTSIDE_DOCUMENTS = ("facts " + "\u00a7", "../" + "shared", "DESIGN" + ".md")
# "#12" as an issue reference, not a quoted colour ("#999") or an anchor ("&#12", "/#12")
ISSUE = re.compile(r"\bissues? +#?\d+\b|(?<![\w&/#\"'])#\d+\b", re.IGNORECASE)
# 7 to 40 hex digits with at least one letter and one digit: a (short) commit hash
COMMIT = re.compile(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}\b")
TEXT_SUFFIXES = {".py", ".sh", ".proto", ".md", ".toml", ".txt", ".js", ".mjs", ".cfg",
                 ".ini", ".yaml", ".yml", ".json", ""}


def tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--", *CODE_FOLDERS], cwd=ROOT,
                             capture_output=True, check=True, timeout=60).stdout
        paths = [ROOT / p for p in out.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every file
        paths = [p for d in CODE_FOLDERS for p in (ROOT / d).rglob("*") if p.is_file()]
    return [p for p in paths if p.suffix in TEXT_SUFFIXES and p.is_file()
            and not p.name.endswith(("_pb2.py", "_pb2_grpc.py", "_pb2.pyi"))]


def comments(path: Path, text: str) -> list[tuple[int, str]]:
    """(line, text) of the comments of a file: in Python, `#` comments and docstrings
    (string statements); elsewhere what follows `#` or `//` on a line."""
    if path.suffix == ".py":
        out: list[tuple[int, str]] = []
        previous = tokenize.NEWLINE
        try:
            for tok in tokenize.generate_tokens(io.StringIO(text).readline):
                statement_start = previous in (tokenize.NEWLINE, tokenize.NL, tokenize.INDENT,
                                               tokenize.DEDENT)
                if tok.type == tokenize.COMMENT or (tok.type == tokenize.STRING
                                                    and statement_start):
                    out.append((tok.start[0], tok.string))
                if tok.type not in (tokenize.COMMENT, tokenize.NL):
                    previous = tok.type
        except (tokenize.TokenError, SyntaxError):
            pass
        return out
    if path.suffix in (".json", ".npy"):
        return []
    found = []
    for n, line in enumerate(text.splitlines(), 1):
        m = re.search(r"(?:^|\s)(?:#|//)(.*)", line)
        if m:
            found.append((n, m.group(1)))
    return found


def problems(path: Path, text: str) -> list[str]:
    """What in `text` (the contents of `path`) points outside the project."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        for doc in OUTSIDE_DOCUMENTS:
            if doc.lower() in line.lower():
                out.append(f"{path}:{n}: cites {doc!r}, a document outside the repository")
        m = ISSUE.search(line)
        if m and path.suffix != ".json":
            out.append(f"{path}:{n}: issue reference {m.group(0)!r}")
    for n, comment in comments(path, text):
        for k, line in enumerate(comment.splitlines()):
            m = COMMIT.search(line)
            if m:
                out.append(f"{path}:{n + k}: commit hash {m.group(0)!r} in a comment")
    return out


def test_no_code_file_points_outside_the_project() -> None:
    files = tracked_files()
    assert any(p.name == "inference.py" for p in files), "the code folders were not found"
    found = [msg for p in files for msg in problems(p.relative_to(ROOT), p.read_text(
        errors="replace"))]
    assert not found, "\n".join(found)


@pytest.mark.parametrize("text, what", [
    ("# see " + "facts " + "\u00a7" + "3.2\n", "a document outside"),
    ('"""' + "Facts " + "\u00a7" + '5.2: min over the flips."""\n', "a document outside"),
    ('"""As in ' + "DESIGN" + '.md."""\n', "a document outside"),
    ("x = 1  # from " + "../" + "shared/ref\n", "a document outside"),
    ("# the target of " + "issue" + " 4\n", "issue reference"),
    ("# fixed in " + "#" + "12\n", "issue reference"),
    ("# the layout up to 9b02df9\n", "commit hash"),
    ('def f():\n    """Trained by e0be2d3."""\n', "commit hash"),
])
def test_the_check_catches_each_kind_of_reference(text: str, what: str) -> None:
    assert any(what in msg for msg in problems(Path("x.py"), text))


def test_the_check_leaves_code_and_data_alone() -> None:
    text = ('SHA = "62a76b07b303b4272d30e04b063cb948db193e2ad14472f35f331fb011bb1574"\n'
            "# 16384 samples, 0.0075 m voxels, decoder block #k\n"
            "colour = '#ff0000'  # red\n")
    assert problems(Path("x.py"), text) == []
