"""Credentials and certificates on disk: what a user's mistakes give (one line, exit 2)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from cryptography import x509

from dpdp.experiments.certificates import make_certificates, parse_host
from dpdp.experiments.credentials import load_guard, make_credentials
from dpdp.protocol import keys
from dpdp.protocol.auth import Member
from dpdp.protocol.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


def test_made_credentials_load_seal_and_open_between_members(tmp_path):
    roster = make_credentials(tmp_path, "r1", 3)
    assert len(roster.defenders) == 3
    assert oct(os.stat(tmp_path / "defender_1.key").st_mode & 0o777) == "0o600"
    world = load_guard(tmp_path, Member("world", 0), "r1")
    d1 = load_guard(tmp_path, Member("defender", 1), "r1")
    key = keys.obs_key("r1", 1)
    assert d1.opener.unseal(key, world.seal(key, b"obs")) == b"obs"
    key = keys.to_world_key("r1", 1)
    assert world.opener.unseal(key, d1.seal(key, b"plan")) == b"plan"


def test_load_guard_names_what_is_wrong(tmp_path):
    make_credentials(tmp_path / "c", "r1", 2)
    with pytest.raises(ConfigError, match="cannot read the roster"):
        load_guard(tmp_path / "missing", Member("world", 0), "r1")
    with pytest.raises(ConfigError, match="the roster is of run 'r1', this is run 'r2'"):
        load_guard(tmp_path / "c", Member("world", 0), "r2")
    with pytest.raises(ConfigError, match="defender 5 is not in the roster"):
        load_guard(tmp_path / "c", Member("defender", 5), "r1")
    make_credentials(tmp_path / "other", "r1", 2)
    (tmp_path / "c" / "defender_1.key").write_text((tmp_path / "other" / "defender_1.key").read_text())
    with pytest.raises(ConfigError, match="this key is not the key of defender 1"):
        load_guard(tmp_path / "c", Member("defender", 1), "r1")
    (tmp_path / "c" / "defender_0.key").write_text("not hex\n")
    with pytest.raises(ConfigError, match="defender_0.key: not a private key"):
        load_guard(tmp_path / "c", Member("defender", 0), "r1")
    (tmp_path / "c" / "roster.json").write_text(json.dumps({"run_id": "r1"}))
    with pytest.raises(ConfigError, match="roster.json: not a roster"):
        load_guard(tmp_path / "c", Member("world", 0), "r1")


def _dpdp(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dpdp.experiments.cli", *argv], capture_output=True, text=True, timeout=60, cwd=REPO
    )


def test_a_process_of_an_authenticated_run_without_credentials_is_one_line_exit_2(tmp_path):
    r = _dpdp("defender", "--id", "0", "--run-id", "r1")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "dpdp defender: error: run 'r1' authenticates its messages: give defender 0's --credentials DIR (made by "
        "dpdp credentials or dpdp swarm), or run every process with --no-authenticate"
    ]
    make_credentials(tmp_path, "r1", 2)
    r = _dpdp("world", "--run-id", "r2", "--credentials", str(tmp_path))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "is of run 'r1'" in r.stderr
    r = _dpdp("credentials", "--run-id", "bad/id", "--defenders", "2", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "invalid run id" in r.stderr


def test_certificates_name_each_host_and_its_addresses(tmp_path):
    make_certificates(tmp_path, [parse_host("a=10.0.0.1,gw.example"), parse_host("b")])
    cert = x509.load_pem_x509_certificate((tmp_path / "a.pem").read_bytes())
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    cert.verify_directly_issued_by(ca)
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert sorted(map(str, sans.get_values_for_type(x509.IPAddress))) == ["10.0.0.1", "127.0.0.1"]
    assert sans.get_values_for_type(x509.DNSName) == ["a", "gw.example", "localhost"]
    conf = json.loads((tmp_path / "b.json5").read_text())["transport"]["link"]
    assert conf["protocols"] == ["tls"] and conf["tls"]["enable_mtls"] is True
    assert conf["tls"]["connect_certificate"].endswith("b.pem")
    for bad in ("", "a b", "a=1.2.3.4,bad host"):
        with pytest.raises(ConfigError):
            parse_host(bad)
    with pytest.raises(ConfigError, match="must differ"):
        make_certificates(tmp_path, [parse_host("a"), parse_host("a")])
