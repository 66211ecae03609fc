"""The repository stands on its own: no file of the project names a path outside it, and
no code or documentation reads as a development log (docs/design.md, "Developing").

A clone is all a reader has, so a reference to a design note elsewhere on a development
machine, or to that machine's home or work folders, is a dead end. History belongs to
git, not to the code's comments or the docs.
"""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Built from pieces so that this file does not match its own patterns.
_SEP = "/"
OUTSIDE = re.compile(
    "|".join(
        [
            re.escape(".." + _SEP + "shared"),  # a sibling folder of the checkout
            re.escape("shared" + _SEP + "design"),  # the development machine's design notes
            r"(?<![\w.~-])" + re.escape(_SEP + "work" + _SEP),  # absolute work folders
            r"(?<![\w.~-])" + re.escape(_SEP + "root" + _SEP),  # root's home
            r"(?<![\w.~-])" + re.escape(_SEP + "home" + _SEP) + r"\w",  # a user's home
        ]
    )
)
DEVLOG = re.compile(r"\bstop [0-9]+|\bthis " + "stop" + r"\b|\blast " + "stop" + r"\b", re.IGNORECASE)
SKIP_DIRS = {".git", ".venv", "data", "runs", "build", "__pycache__", ".pytest_cache"}


def project_files() -> list[Path]:
    """The tracked files (``git ls-files``); outside a git checkout, the source tree
    without virtual environments, data, runs and build output."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=30)
        names = [n for n in out.stdout.decode().split("\0") if n]
        if names:
            return [ROOT / n for n in names if (ROOT / n).is_file()]
    except (OSError, subprocess.SubprocessError):
        pass
    return [
        p
        for p in ROOT.rglob("*")
        if p.is_file()
        and not any(part in SKIP_DIRS or part.endswith(".egg-info") for part in p.relative_to(ROOT).parts)
    ]


def text_of(path: Path) -> str | None:
    """The file's text, or None for a binary file (a NUL byte or not UTF-8)."""
    data = path.read_bytes()
    if b"\0" in data:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def hits(pattern: re.Pattern, paths) -> list[str]:
    out = []
    for p in paths:
        text = text_of(p)
        if text is None:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if m := pattern.search(line):
                out.append(f"{p.relative_to(ROOT).as_posix()}:{n}: {m.group(0)!r}")
    return out


def test_the_patterns_catch_what_they_are_for():
    assert OUTSIDE.search("see ../" + "shared/notes.md")
    assert OUTSIDE.search("the " + "shared/" + "design notes")
    assert OUTSIDE.search("a model at /" + "work/main/experiments/models/x.npz")
    assert OUTSIDE.search("cd /" + "root/src")
    assert OUTSIDE.search("/" + "home/alice/dpdp")
    assert not OUTSIDE.search("docs/design.md and results/table1.md")
    assert not OUTSIDE.search("the team's homework/ folder, a network/ key")
    assert DEVLOG.search("measured in " + "Stop" + " 24")
    assert DEVLOG.search("as this " + "stop found")
    assert not DEVLOG.search("a defender may stop early; non-stop; stops 3 times")


def test_no_project_file_names_a_path_outside_the_repository():
    files = project_files()
    assert len(files) > 50, "the project's files were not found"
    assert hits(OUTSIDE, files) == []


def test_no_development_log_in_code_or_docs():
    files = [p for p in project_files() if p.suffix in (".py", ".md")]
    assert len(files) > 50, "the project's files were not found"
    assert hits(DEVLOG, files) == []
