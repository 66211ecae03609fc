"""protocol/ imports nothing of ours outside protocol/, and only zenoh_bus imports zenoh."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from tests.test_layering import parse

PKG = Path(__file__).resolve().parents[2] / "protocol"


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(parse(path)):  # (ast.parse, again on CPython 3.11's spurious SystemError)
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_import_rules():
    files = sorted(PKG.glob("*.py"))
    assert len(files) >= 9
    for f in files:
        mods = _imports(f)
        assert not mods & {"agents", "worldsim", "experiments"}, f
        assert ("zenoh" in mods) == (f.name == "zenoh_bus.py"), f


def test_importing_protocol_does_not_load_zenoh():
    code = ("import sys, protocol.codec, protocol.keys, protocol.transport, protocol.channel, protocol.seeds;"
            "print('zenoh' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30, check=True)
    assert out.stdout.strip() == "False"
