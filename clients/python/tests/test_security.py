"""TLS, mutual TLS and bearer tokens from the Python client, against the real server, with
certificates generated here (nothing secret is committed)."""

from __future__ import annotations

import datetime
import ipaddress

import grpc
import numpy as np
import pytest

import uav_env
from uav_env.connection import Credentials

x509 = pytest.importorskip("cryptography.x509")
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import NameOID  # noqa: E402

SERVICE = "uav_env.v1.UavEnv"


class _Ca:
    """A throwaway CA that issues PEM certificates."""

    def __init__(self, name: str) -> None:
        self.key = ec.generate_private_key(ec.SECP256R1())
        self.name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
        self.cert = (
            self._builder(self.name, self.key.public_key())
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(self.key, hashes.SHA256())
        )
        self.pem = self.cert.public_bytes(serialization.Encoding.PEM)

    def _builder(self, subject, public_key):
        """A certificate of `subject` that this CA signs (the CA's own included)."""
        now = datetime.datetime.now(datetime.timezone.utc)
        return (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(self.name)
            .public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
        )

    def issue(self, dns: list[str], ips: list[str] = ()) -> tuple[bytes, bytes]:
        """(certificate PEM, key PEM)."""
        key = ec.generate_private_key(ec.SECP256R1())
        names = [x509.DNSName(d) for d in dns] + [
            x509.IPAddress(ipaddress.ip_address(i)) for i in ips
        ]
        cert = (
            self._builder(
                x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, (dns or ips)[0])]),
                key.public_key(),
            )
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .sign(self.key, hashes.SHA256())
        )
        key_pem = key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
        return cert.public_bytes(serialization.Encoding.PEM), key_pem


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    ca, client_ca, other = _Ca("server CA"), _Ca("client CA"), _Ca("another CA")
    cert, key = ca.issue(["localhost", "uav-env.test"], ["127.0.0.1"])
    client = client_ca.issue(["trainer"])
    files = {
        "ca": ca.pem,
        "other_ca": other.pem,
        "cert": cert,
        "key": key,
        "client_ca": client_ca.pem,
        "client_cert": client[0],
        "client_key": client[1],
    }
    paths = {}
    for name, data in files.items():
        paths[name] = d / f"{name}.pem"
        paths[name].write_bytes(data)
    return files, paths


@pytest.fixture(scope="module")
def tls_server(server_binary, pki):
    _, p = pki
    args = ["--tls-cert", str(p["cert"]), "--tls-key", str(p["key"])]
    with uav_env.LocalServer(server_binary, args=args) as s:
        yield s


@pytest.fixture(scope="module")
def mtls_server(server_binary, pki):
    _, p = pki
    args = ["--tls-cert", str(p["cert"]), "--tls-key", str(p["key"])]
    args += ["--tls-client-ca", str(p["client_ca"])]
    with uav_env.LocalServer(server_binary, args=args) as s:
        yield s


@pytest.fixture(scope="module")
def token_server(server_binary, tmp_path_factory):
    f = tmp_path_factory.mktemp("tokens") / "tokens"
    f.write_text("# one token per line\nright-token\n")
    with uav_env.LocalServer(server_binary, args=["--auth-token-file", str(f)]) as s:
        yield s


@pytest.fixture(autouse=True)
def _no_credentials_from_the_environment(monkeypatch):
    for name in ["TLS_CA", "TLS_CERT", "TLS_KEY", "TLS_SERVER_NAME", "TOKEN", "TOKEN_FILE"]:
        monkeypatch.delenv(f"UAV_ENV_{name}", raising=False)


def _health(connection: uav_env.Connection) -> int:
    """grpc.health.v1.Health/Check for the API, on the connection's channel: the status enum."""
    service = SERVICE.encode()
    call = connection.channel.unary_unary(
        "/grpc.health.v1.Health/Check",
        request_serializer=lambda s: b"\n" + bytes([len(s)]) + s,
        response_deserializer=lambda b: b,
    )
    reply = call(service, timeout=5)
    assert reply[:1] == b"\x08", reply
    return reply[1]


def _steps(address: str, **kw) -> None:
    with uav_env.VectorClient(address, num_arenas=2, seed=1, **kw) as env:
        env.reset()
        env.step(np.zeros((2, env.uavs_per_arena, env.act_dim), np.float32))
    with uav_env.VectorClient(address, num_arenas=2, seed=1, stream=True, **kw) as env:
        env.reset()
        env.step(np.zeros((2, env.uavs_per_arena, env.act_dim), np.float32))


def test_tls_with_the_right_ca(tls_server, pki):
    files, paths = pki
    for ca in (files["ca"], str(paths["ca"]), files["ca"].decode()):
        with uav_env.connect(tls_server.address, tls_ca=ca, timeout=5) as c:
            assert c.server_info().server_version
    _steps(tls_server.address, tls_ca=files["ca"])


def test_tls_with_a_wrong_ca_or_none_fails(tls_server, pki):
    files, _ = pki
    with uav_env.connect(tls_server.address, tls_ca=files["other_ca"], timeout=3) as c:
        with pytest.raises(uav_env.ServerUnavailable):
            c.server_info()
    with uav_env.connect(tls_server.address, timeout=3) as c:
        with pytest.raises(uav_env.UavEnvError):
            c.server_info()


def test_tls_server_name_override(tls_server, pki):
    files, _ = pki
    port = tls_server.address.rsplit(":", 1)[1]
    # The certificate names uav-env.test; connecting by IP with that name checked passes, a name
    # it does not carry fails.
    good = Credentials(tls_ca=files["ca"], tls_server_name="uav-env.test")
    with uav_env.connect(f"127.0.0.1:{port}", credentials=good, timeout=5) as c:
        c.server_info()
    bad = Credentials(tls_ca=files["ca"], tls_server_name="elsewhere.test")
    with uav_env.connect(f"127.0.0.1:{port}", credentials=bad, timeout=3) as c:
        with pytest.raises(uav_env.ServerUnavailable):
            c.server_info()


def test_mutual_tls_needs_a_client_certificate(mtls_server, pki):
    files, _ = pki
    full = Credentials(
        tls_ca=files["ca"], tls_cert=files["client_cert"], tls_key=files["client_key"]
    )
    with uav_env.connect(mtls_server.address, credentials=full, timeout=5) as c:
        assert c.server_info().server_version
    _steps(mtls_server.address, credentials=full)
    with uav_env.connect(mtls_server.address, tls_ca=files["ca"], timeout=3) as c:
        with pytest.raises(uav_env.UavEnvError):
            c.server_info()


def test_the_right_token_passes(token_server):
    with uav_env.connect(token_server.address, token="right-token") as c:
        assert c.server_info().server_version
    _steps(token_server.address, token="right-token")


@pytest.mark.parametrize("token", [None, "wrong-token", "right-token-not"])
def test_a_missing_or_wrong_token_is_unauthenticated(token_server, token):
    with uav_env.connect(token_server.address, token=token) as c:
        with pytest.raises(uav_env.Unauthenticated) as e:
            c.server_info()
        assert e.value.code == grpc.StatusCode.UNAUTHENTICATED
        with pytest.raises(uav_env.Unauthenticated):
            uav_env.VectorClient(c, num_arenas=1)


def test_health_stays_open_without_a_token(token_server):
    with uav_env.connect(token_server.address) as c:
        assert _health(c) == 1  # SERVING


def test_credentials_come_from_the_environment(token_server, tmp_path, monkeypatch):
    f = tmp_path / "token"
    f.write_text("# comment\nright-token\n")
    monkeypatch.setenv("UAV_ENV_TOKEN_FILE", str(f))
    assert Credentials.from_env().token == "right-token"
    with uav_env.connect(token_server.address) as c:
        c.server_info()
    monkeypatch.setenv("UAV_ENV_TOKEN", "wrong-token")  # UAV_ENV_TOKEN wins over the file
    with uav_env.connect(token_server.address) as c:
        with pytest.raises(uav_env.Unauthenticated):
            c.server_info()
    # Explicit arguments win over the environment.
    with uav_env.connect(token_server.address, token="right-token") as c:
        c.server_info()


def test_dns_targets_check_the_name_in_the_certificate(tls_server, pki, monkeypatch):
    import socket

    files, _ = pki
    port = int(tls_server.address.rsplit(":", 1)[1])
    real = socket.getaddrinfo

    def fake(host, port_, *a, **k):
        if host == "uav-env.test":
            return [(socket.AF_INET, socket.SOCK_STREAM, 6, "", ("127.0.0.1", int(port_)))]
        return real(host, port_, *a, **k)

    monkeypatch.setattr(socket, "getaddrinfo", fake)
    (c,) = uav_env.connect_all(f"dns:///uav-env.test:{port}", tls_ca=files["ca"], timeout=5)
    try:
        assert c.address == f"127.0.0.1:{port}"
        assert c.credentials.tls_server_name == "uav-env.test"
        c.server_info()
    finally:
        c.close()
