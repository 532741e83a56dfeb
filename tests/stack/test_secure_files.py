"""The trust directory (CA, certificates, credentials file) and the access control derived from the key templates.

No network: these check the files and the zenoh configuration the secure stack is started with.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtensionOID

from langcost.config.stack import ZenohConfig
from langcost.stack import acl, protocol, secure
from langcost.stack.compose import ServiceSpec, localize
from langcost.stack.session import config_dict, zenoh_config


@pytest.fixture(scope="module")
def trust(tmp_path_factory: pytest.TempPathFactory) -> secure.TrustDir:
    return secure.ensure(tmp_path_factory.mktemp("trust") / "dir")


def cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_every_principal_has_a_certificate_signed_by_the_ca_with_its_name(trust: secure.TrustDir) -> None:
    ca = cert(trust.ca)
    assert ca.extensions.get_extension_for_oid(ExtensionOID.BASIC_CONSTRAINTS).value.ca
    for name in acl.PRINCIPALS:
        c = trust.credentials(name)
        leaf = cert(c.cert)
        leaf.verify_directly_issued_by(ca)  # raises if another key signed it
        assert secure.common_name(leaf) == name
        sans = leaf.extensions.get_extension_for_oid(ExtensionOID.SUBJECT_ALTERNATIVE_NAME).value
        assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
        assert sans.get_values_for_type(x509.DNSName) == ["localhost"]
        assert not leaf.extensions.get_extension_for_oid(ExtensionOID.BASIC_CONSTRAINTS).value.ca
        assert stat.S_IMODE(os.stat(c.key).st_mode) == 0o600
    assert set(acl.ROLES) == {"operator", "viewer"}


def test_a_second_run_reuses_the_same_files(trust: secure.TrustDir) -> None:
    before = {p.name: p.read_bytes() for p in trust.path.iterdir()}
    again = secure.ensure(trust.path)
    assert {p.name: p.read_bytes() for p in again.path.iterdir()} == before


def test_the_credentials_file_records_every_certificate(trust: secure.TrustDir) -> None:
    doc = json.loads((trust.path / secure.CREDENTIALS).read_text())
    assert set(doc["principals"]) == set(acl.PRINCIPALS)
    for name, rec in doc["principals"].items():
        assert rec["sha256"] == secure.fingerprint(cert(trust.path / rec["cert"]))
        assert rec["kind"] == acl.PRINCIPALS[name].kind


def copy(trust: secure.TrustDir, to: Path) -> Path:
    to.mkdir()
    for p in trust.path.iterdir():
        (to / p.name).write_bytes(p.read_bytes())
        os.chmod(to / p.name, stat.S_IMODE(os.stat(p).st_mode))
    return to


def test_a_replaced_certificate_is_an_error_naming_it(trust: secure.TrustDir, tmp_path: Path) -> None:
    d = copy(trust, tmp_path / "t")
    (d / "sim.crt").write_bytes((d / "control.crt").read_bytes())  # a valid certificate, but not sim's
    with pytest.raises(secure.TrustError, match=r"sim\.crt: is not the certificate credentials.json records"):
        secure.ensure(d)
    assert (d / "sim.crt").read_bytes() == (d / "control.crt").read_bytes()  # nothing was overwritten


def test_a_mismatched_key_or_a_damaged_file_is_an_error(trust: secure.TrustDir, tmp_path: Path) -> None:
    d = copy(trust, tmp_path / "k")
    (d / "viewer.key").write_bytes((d / "operator.key").read_bytes())
    with pytest.raises(secure.TrustError, match=r"viewer\.key: is not the private key of .*viewer\.crt"):
        secure.ensure(d)
    d = copy(trust, tmp_path / "c")
    (d / "ca.crt").write_bytes(b"-----BEGIN CERTIFICATE-----\nnot base64\n-----END CERTIFICATE-----\n")
    with pytest.raises(secure.TrustError, match=r"ca\.crt: not a PEM certificate"):
        secure.ensure(d)
    d = copy(trust, tmp_path / "j")
    (d / secure.CREDENTIALS).write_text("{")
    with pytest.raises(secure.TrustError, match="credentials.json: not valid JSON"):
        secure.ensure(d)


def test_a_certificate_from_another_ca_is_an_error(trust: secure.TrustDir, tmp_path: Path) -> None:
    d = copy(trust, tmp_path / "o")
    other = secure.ensure(tmp_path / "other")
    (d / "sim.crt").write_bytes((other.path / "sim.crt").read_bytes())
    (d / "sim.key").write_bytes((other.path / "sim.key").read_bytes())
    doc = json.loads((d / secure.CREDENTIALS).read_text())  # even with the record updated to match
    doc["principals"]["sim"]["sha256"] = secure.fingerprint(cert(d / "sim.crt"))
    (d / secure.CREDENTIALS).write_text(json.dumps(doc))
    with pytest.raises(secure.TrustError, match=r"sim\.crt: not signed by"):
        secure.ensure(d)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_an_unreadable_key_is_an_error(trust: secure.TrustDir, tmp_path: Path) -> None:
    d = copy(trust, tmp_path / "u")
    os.chmod(d / "inference.key", 0)
    with pytest.raises(secure.TrustError, match=r"inference\.key: cannot be read"):
        secure.ensure(d)


def test_certificates_without_a_credentials_file_are_refused(tmp_path: Path) -> None:
    (tmp_path / "ca.crt").write_text("something else's")
    with pytest.raises(secure.TrustError, match="no credentials.json: not a langcost trust directory"):
        secure.ensure(tmp_path)


def test_the_router_config_has_mtls_and_the_access_control(trust: secure.TrustDir) -> None:
    spec = ServiceSpec("router", ["langcost", "router"], {"LC_ZENOH_LISTEN": "tcp/0.0.0.0:7447"})
    env = localize(spec, 7460, trust=trust)
    assert env["LC_ZENOH_LISTEN"] == "tls/127.0.0.1:7460"
    zc = ZenohConfig(
        listen=env["LC_ZENOH_LISTEN"],
        tls_root_ca=env["LC_ZENOH_TLS_ROOT_CA"],
        tls_cert=env["LC_ZENOH_TLS_CERT"],
        tls_key=env["LC_ZENOH_TLS_KEY"],
        tls_mtls=True,
        access_control=env["LC_ZENOH_ACCESS_CONTROL"],
    )
    d = config_dict(zc, "router")
    assert d["transport/link/tls/listen_certificate"].endswith("router.crt")
    assert d["transport/link/tls/enable_mtls"] is True
    assert d["access_control"] == acl.access_control()
    zenoh_config(zc, "router")  # zenoh accepts every key and the whole section
    sim = localize(ServiceSpec("sim-1", ["langcost", "sim"], {}), 7460, trust=trust)
    assert sim["LC_ZENOH_CONNECT"] == "tls/127.0.0.1:7460" and sim["LC_ZENOH_TLS_CERT"].endswith("/sim.crt")
    web = localize(ServiceSpec("viewer", ["langcost", "viewer"], {}), 7460, trust=trust)
    assert web["LC_ZENOH_TLS_CERT"].endswith("/web.crt")


def test_an_unusable_access_control_file_is_an_error(tmp_path: Path) -> None:
    bad = tmp_path / "acl.json"
    bad.write_text('{"enabled": false}')
    with pytest.raises(ValueError, match='must hold an object with "enabled": true'):
        config_dict(ZenohConfig(access_control=str(bad)), "router")
    with pytest.raises(ValueError, match="cannot read"):
        config_dict(ZenohConfig(access_control=str(tmp_path / "missing.json")), "router")


def test_every_grant_names_a_key_template_and_every_template_is_granted() -> None:
    templates = {protocol.pattern(n) for n in protocol.KEY_TEMPLATES}
    used: set[str] = set()
    for p in acl.PRINCIPALS.values():
        g = p.grants
        for k in g.publishes + g.subscribes + g.serves + g.asks:
            assert any(acl.includes(t, k) for t in templates), (p.name, k)
            used |= {t for t in templates if acl.includes(t, k)}
        assert set(g.tokens) <= set(protocol.ENTITIES)
    assert used == templates - {protocol.pattern("alive")}  # liveliness: everyone, by its own rule


def test_the_viewer_role_reads_and_asks_for_nothing_that_changes_the_stack() -> None:
    viewer, operator = acl.PRINCIPALS["viewer"].grants, acl.PRINCIPALS["operator"].grants
    for req in acl.REQUESTS:
        assert not viewer.may_ask(protocol.pattern(req))
        assert operator.may_ask(protocol.pattern(req))
    assert not viewer.may_ask(protocol.key("goal", env=0))
    assert viewer.may_ask(protocol.key("status", env=3)) and viewer.may_ask(protocol.pattern("scene"))
    assert not viewer.publishes and not viewer.serves and not viewer.tokens
    assert acl.denial("viewer", "correct") == ("access denied: the viewer role may not say corrections (lc/correct)")


def test_only_inference_answers_corrections_and_publishes_language_costs() -> None:
    serving = [n for n, p in acl.PRINCIPALS.items() if any(acl.includes(k, "lc/correct") for k in p.grants.serves)]
    publishing = [
        n for n, p in acl.PRINCIPALS.items() if any(acl.includes(k, "lc/env/0/lcost") for k in p.grants.publishes)
    ]
    assert serving == publishing == ["inference"]


def test_includes_follows_zenoh_wildcards() -> None:
    assert acl.includes("lc/env/*/status", "lc/env/3/status")
    assert acl.includes("lc/env/*/status", "lc/env/*/status")
    assert not acl.includes("lc/env/*/status", "lc/env/**")
    assert acl.includes("lc/alive/**", "lc/alive/env/3")
    assert not acl.includes("lc/correct", "lc/**")


def test_a_client_loads_an_existing_directory_and_connects_over_tls(trust: secure.TrustDir, tmp_path: Path) -> None:
    got = secure.load(trust.path, ("viewer",))
    zc = got.client_config(ZenohConfig(connect="tcp/127.0.0.1:7460, tls/10.0.0.2:7447"), "viewer")
    assert zc.connect == "tls/127.0.0.1:7460, tls/10.0.0.2:7447"
    assert zc.tls_cert.endswith("/viewer.crt") and zc.tls_key.endswith("/viewer.key") and zc.tls_mtls
    with pytest.raises(secure.TrustError, match="create the trust directory with `langcost up --secure"):
        secure.load(tmp_path, ("operator",))
    assert not any(tmp_path.iterdir())  # a client never creates one


def test_the_roles_table_in_the_docs_is_what_the_code_grants() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "stack.md").read_text()
    assert acl.markdown_table() in doc
