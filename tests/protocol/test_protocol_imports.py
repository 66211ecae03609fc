"""protocol/ imports nothing of ours outside protocol/, and only zenoh_bus imports zenoh."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from tests.test_layering import parse

PKG = Path(__file__).resolve().parents[2] / "protocol"


def _top(module: str) -> str:
    """The first name of ``module`` below the ``dpdp`` package (``dpdp.agents.x`` -> ``agents``)."""
    parts = module.split(".")
    return parts[1] if parts[0] == "dpdp" and len(parts) > 1 else parts[0]


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(parse(path)):  # (ast.parse, again on CPython 3.11's spurious SystemError)
        if isinstance(node, ast.Import):
            out.update(_top(a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(_top(node.module))
    return out


def test_import_rules():
    files = sorted(PKG.glob("*.py"))
    assert len(files) >= 9
    for f in files:
        mods = _imports(f)
        assert not mods & {"agents", "worldsim", "experiments"}, f
        assert ("zenoh" in mods) == (f.name == "zenoh_bus.py"), f


def test_importing_protocol_does_not_load_zenoh():
    code = (
        "import sys, dpdp.protocol.codec, dpdp.protocol.keys, dpdp.protocol.transport, dpdp.protocol.channel, dpdp.protocol.seeds;"
        "print('zenoh' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30, check=True)
    assert out.stdout.strip() == "False"
