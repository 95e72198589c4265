"""tpmp keys: the CA, certificates rustls accepts, signing keys, safe permissions, no overwrite."""

from __future__ import annotations

import stat
import subprocess
import sys
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtensionOID, NameOID

from agent.errors import ConfigError
from agent.pki import add_gcs, add_uav, endpoint_host, init_keys, read_roster

pytestmark = pytest.mark.live

REPO = Path(__file__).parents[2]


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_init_makes_a_ca_certificates_and_signing_keys_with_safe_permissions(
    tmp_path: Path,
) -> None:
    out = tmp_path / "keys"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tpmp",
            "keys",
            "init",
            "--swarm",
            str(REPO / "config/demo.toml"),
            "--out",
            str(out),
            "--gcs",
            "ops",
            "--gcs",
            "laptop",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert _mode(out) == 0o700
    for p in out.iterdir():
        private = p.name.endswith(".key")
        assert _mode(p) == (0o600 if private else 0o644), p
    roster = read_roster(out)
    assert roster.swarm == "demo"
    assert roster.uavs == (0, 1, 2, 3, 4, 5)
    assert roster.ground_stations == ("laptop", "ops")
    cert = x509.load_pem_x509_certificate((out / "uav-3.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "uav-3.demo"
    sans = cert.extensions.get_extension_for_oid(ExtensionOID.SUBJECT_ALTERNATIVE_NAME).value
    assert "uav-3.demo" in sans.get_values_for_type(x509.DNSName)
    assert [str(a) for a in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    signing = (out / "uav-3.mavlink.key").read_text().strip()
    assert len(bytes.fromhex(signing)) == 32
    assert signing != (out / "uav-4.mavlink.key").read_text().strip()
    # init again, add an existing UAV again: refused, nothing overwritten
    before = (out / "ca.key").read_bytes()
    again = subprocess.run(
        [
            sys.executable,
            "-m",
            "tpmp",
            "keys",
            "init",
            "--swarm",
            str(REPO / "config/demo.toml"),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr
    assert (out / "ca.key").read_bytes() == before
    with pytest.raises(ConfigError, match="refusing to overwrite"):
        add_uav(out, 3)


def test_add_uav_and_gcs_extend_the_roster(tmp_path: Path) -> None:
    out = tmp_path / "k"
    init_keys(out, "s1", [(0, ["127.0.0.1"])], ["ops"])
    add_uav(out, 7, ["uav7.local"])
    add_gcs(out, "field-2")
    roster = read_roster(out)
    assert roster.uavs == (0, 7) and roster.ground_stations == ("field-2", "ops")
    cert = x509.load_pem_x509_certificate((out / "uav-7.pem").read_bytes())
    sans = cert.extensions.get_extension_for_oid(ExtensionOID.SUBJECT_ALTERNATIVE_NAME).value
    assert sans.get_values_for_type(x509.DNSName) == ["uav-7.s1", "uav7.local"]
    with pytest.raises(ConfigError, match="ground station name"):
        add_gcs(out, "Bad/Name")


def test_a_foreign_certificate_in_the_folder_is_an_error(tmp_path: Path) -> None:
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    init_keys(ours, "s1", [(0, [])], ["ops"])
    init_keys(theirs, "s1", [(0, [])], ["ops"])
    (ours / "gcs-intruder.pem").write_bytes((theirs / "gcs-ops.pem").read_bytes())
    with pytest.raises(ConfigError, match="not a certificate of swarm 's1'"):
        read_roster(ours)


def test_a_mislabelled_certificate_is_an_error(tmp_path: Path) -> None:
    out = tmp_path / "k"
    init_keys(out, "s1", [(0, []), (1, [])], [])
    (out / "uav-1.pem").unlink()
    (out / "uav-1.pem").write_bytes((out / "uav-0.pem").read_bytes())
    with pytest.raises(ConfigError, match=r"expected 'uav-1\.s1'"):
        read_roster(out)


@pytest.mark.parametrize(
    ("endpoint", "host"),
    [
        ("tls/127.0.0.1:7447", "127.0.0.1"),
        ("tls/[::1]:7447", "::1"),
        ("tls/uav3.local:7447#iface=wlan0", "uav3.local"),
        ("quic/10.0.0.3:7447?x=1", "10.0.0.3"),
    ],
)
def test_endpoint_host(endpoint: str, host: str) -> None:
    assert endpoint_host(endpoint) == host


def test_add_commands_of_the_cli(tmp_path: Path) -> None:
    out = tmp_path / "k"
    init_keys(out, "demo", [(0, ["127.0.0.1"])], [])
    tpmp = [sys.executable, "-m", "tpmp", "keys"]
    swarm = str(REPO / "config/demo.toml")
    for argv in (
        ["add-uav", "3", "--dir", str(out), "--swarm", swarm],
        ["add-uav", "9", "--dir", str(out), "--host", "10.0.0.9"],
        ["add-gcs", "laptop", "--dir", str(out)],
    ):
        r = subprocess.run([*tpmp, *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
    assert read_roster(out).uavs == (0, 3, 9)
    cert = x509.load_pem_x509_certificate((out / "uav-9.pem").read_bytes())
    sans = cert.extensions.get_extension_for_oid(ExtensionOID.SUBJECT_ALTERNATIVE_NAME).value
    assert [str(a) for a in sans.get_values_for_type(x509.IPAddress)] == ["10.0.0.9"]
    r = subprocess.run(
        [*tpmp, "add-gcs", "x", "--dir", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "no usable swarm CA" in r.stderr
