"""The house rules of docs/design.md (layering), enforced on the source tree.

Every rule is stated here by package and by module path; no rule exempts files by a
substring of their name.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("agents", "worldsim", "protocol", "experiments")
#: The only modules of the library packages allowed asyncio, clocks, sockets, threads or processes.
EDGES = {"protocol/transport.py", "protocol/edge.py", "protocol/zenoh_bus.py", "agents/node.py", "worldsim/node.py"}
IO = {"asyncio", "time", "socket", "subprocess", "zenoh", "multiprocessing", "threading", "signal"}


def parse(path: Path) -> ast.Module:
    """``ast.parse`` of the file. CPython 3.11's AST converter keeps one recursion counter
    for the whole interpreter (python/cpython#106905), so a thread an earlier test left
    running can make it raise a spurious ``SystemError``; the parse is then done again."""
    src = path.read_text()
    for _ in range(3):
        try:
            return ast.parse(src)
        except SystemError:
            continue
    return ast.parse(src)


def imports(path: Path) -> set[str]:
    """Absolute module names imported by ``path`` (relative imports resolved), with the
    ``dpdp.`` prefix dropped so that a rule names a package as its folder does."""
    tree = parse(path)
    pkg = path.relative_to(ROOT).parent.parts
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = list(pkg[: len(pkg) - node.level + 1]) if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out.add(mod)
            if not node.module:  # "from . import x"
                out.update(f"{mod}.{a.name}" for a in node.names)
    return {m.removeprefix("dpdp.") for m in out}


def modules(pkg: str):
    return sorted((ROOT / pkg).rglob("*.py"))


def rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def offenders(pkgs, rule) -> list[str]:
    return [f"{rel(p)}: {sorted(bad)}" for pkg in pkgs for p in modules(pkg) if (bad := rule(p, imports(p)))]


def test_agents_never_see_the_world_or_the_experiments():
    assert offenders(["agents"], lambda p, ms: {m for m in ms if m.split(".")[0] in ("worldsim", "experiments")}) == []


def test_the_world_never_sees_a_defender_or_the_experiments():
    assert offenders(["worldsim"], lambda p, ms: {m for m in ms if m.split(".")[0] in ("agents", "experiments")}) == []


def test_protocol_imports_nothing_of_ours():
    ours = {"agents", "worldsim", "experiments"}
    assert offenders(["protocol"], lambda p, ms: {m for m in ms if m.split(".")[0] in ours}) == []


def test_libraries_never_import_commands():
    """Commands are leaves: only the CLI imports ``experiments.commands`` (and commands import each other's flags)."""

    def rule(p, ms):
        if rel(p) == "experiments/cli.py" or rel(p).startswith("experiments/commands/"):
            return set()
        return {m for m in ms if m.startswith("dpdp.experiments.commands")}

    assert offenders(PACKAGES, rule) == []


def test_only_the_zenoh_bus_imports_zenoh():
    users = [rel(p) for pkg in PACKAGES for p in modules(pkg) if any(m.split(".")[0] == "zenoh" for m in imports(p))]
    assert users == ["protocol/zenoh_bus.py"]


def test_only_the_recording_module_imports_rerun():
    """rerun is an optional extra (dpdp[viewer]): one module imports it, and only when asked."""
    users = [rel(p) for pkg in PACKAGES for p in modules(pkg) if any(m.split(".")[0] == "rerun" for m in imports(p))]
    assert users == ["experiments/recording.py"]


def test_core_modules_do_no_io():
    """Outside the listed edge modules, the library packages import no asyncio, clock, socket,
    thread, signal, process or zenoh module (experiments is composition and may)."""
    assert all((ROOT / e).exists() for e in EDGES)
    assert (
        offenders(
            ["agents", "worldsim", "protocol"],
            lambda p, ms: set() if rel(p) in EDGES else {m for m in ms if m.split(".")[0] in IO},
        )
        == []
    )


def test_argparse_lives_in_the_commands_only():
    """Flags are parsed by the CLI and the commands; every library takes typed configs."""

    def rule(p, ms):
        if rel(p) == "experiments/cli.py" or rel(p).startswith("experiments/commands/"):
            return set()
        return {m for m in ms if m == "argparse"}

    assert offenders(PACKAGES, rule) == []


#: The core modules that read or write files (model files and scenario files); no other does.
FILE_EDGES = {"agents/_sefron_io.py", "worldsim/scenario.py"}
FILE_CALLS = ("open(", ".read_text(", ".write_text(", ".read_bytes(", ".write_bytes(", "np.load(", "np.savez")


def test_core_modules_touch_no_files_but_the_listed_ones():
    assert all((ROOT / e).exists() for e in FILE_EDGES)
    bad = [
        rel(p)
        for pkg in ("agents", "worldsim", "protocol")
        for p in modules(pkg)
        if rel(p) not in FILE_EDGES | EDGES and any(c in p.read_text() for c in FILE_CALLS)
    ]
    assert bad == []
