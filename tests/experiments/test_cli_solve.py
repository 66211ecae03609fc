import json
import subprocess
import sys

from dpdp.experiments.cli import main

DOC = {
    "n_segments": 36,
    "defender_speed": 1.0,
    "defenders": [0, 18],
    "intruders": [
        {"segment": 2, "arrival_time": 1.0},
        {"segment": 20, "arrival_time": 1.0},
        {"segment": 9, "arrival_time": 0.1},
    ],
}


def test_solve_json(tmp_path, capsys):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(DOC))
    for policy in ("expert", "optimal"):
        assert main(["solve", "--scenario", str(p), "--policy", policy, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out == {"policy": policy, "plans": [[0], [1]], "captured": [0, 1], "success": 200 / 3}


def test_solve_text_and_bad_file(tmp_path, capsys):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(DOC))
    assert main(["solve", "--scenario", str(p)]) == 0
    assert "success: 66.67 %" in capsys.readouterr().out
    p.write_text(json.dumps({**DOC, "defenders": [40]}))
    assert main(["solve", "--scenario", str(p)]) == 2
    assert "defenders[0]: segment 40 out of range" in capsys.readouterr().err


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "dpdp.experiments.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "solve" in r.stdout
