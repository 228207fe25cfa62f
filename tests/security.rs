//! TLS, mutual TLS and bearer tokens against the real binary, with certificates made here by
//! rcgen (nothing secret is committed), and the `probe` subcommand.

use std::path::{Path, PathBuf};
use std::process::Command;

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;
use uav_env_client::{
    Client, ClientError, ClientOptions, LocalServer, LocalServerOptions, SessionOptions,
};
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// A temporary directory removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or_default();
        let dir =
            std::env::temp_dir().join(format!("uav-env-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }

    fn write(&self, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, contents).expect("write temp file");
        p
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A CA, and PEM certificate + key pairs it signs.
struct Ca {
    pem: String,
    issuer: Issuer<'static, KeyPair>,
}

impl Ca {
    fn new(name: &str) -> Self {
        let key = KeyPair::generate().expect("key");
        let mut params = CertificateParams::new(Vec::<String>::new()).expect("params");
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.distinguished_name.push(DnType::CommonName, name);
        let cert = params.self_signed(&key).expect("self-signed CA");
        Self {
            pem: cert.pem(),
            issuer: Issuer::new(params, key),
        }
    }

    /// (certificate PEM, key PEM) for `names` (DNS names or IP addresses).
    fn issue(&self, names: &[&str]) -> (String, String) {
        let key = KeyPair::generate().expect("key");
        let names: Vec<String> = names.iter().map(|s| (*s).to_owned()).collect();
        let cert = CertificateParams::new(names)
            .expect("params")
            .signed_by(&key, &self.issuer)
            .expect("signed");
        (cert.pem(), key.serialize_pem())
    }
}

fn start_with(args: Vec<String>) -> LocalServer {
    LocalServer::start_with(LocalServerOptions {
        binary: Some(server_binary()),
        extra_args: args.into_iter().map(Into::into).collect(),
        ..LocalServerOptions::default()
    })
    .expect("start uav-env-server")
}

fn path_arg(flag: &str, p: &Path) -> [String; 2] {
    [flag.to_owned(), p.display().to_string()]
}

fn options(ca: Option<&str>, token: Option<&str>) -> ClientOptions {
    ClientOptions {
        tls_ca: ca.map(|c| c.as_bytes().to_vec()),
        token: token.map(str::to_owned),
        connect_timeout: std::time::Duration::from_secs(5),
        call_timeout: Some(std::time::Duration::from_secs(10)),
        ..ClientOptions::default()
    }
}

/// Connects with `options` and makes one call; the error of whichever step failed.
async fn call(addr: &str, options: ClientOptions) -> Result<(), ClientError> {
    let client = Client::connect_with(addr, options).await?;
    client.server_info().await.map(|_| ())
}

fn probe(args: &[&str]) -> bool {
    Command::new(server_binary())
        .arg("probe")
        .args(args)
        .output()
        .expect("run probe")
        .status
        .success()
}

#[tokio::test]
async fn tls_needs_the_right_ca() {
    let dir = TempDir::new("tls");
    let ca = Ca::new("uav-env test CA");
    let (cert, key) = ca.issue(&["localhost", "127.0.0.1"]);
    let cert_path = dir.write("server.pem", &cert);
    let key_path = dir.write("server.key", &key);
    let ca_path = dir.write("ca.pem", &ca.pem);
    let mut args = Vec::new();
    args.extend(path_arg("--tls-cert", &cert_path));
    args.extend(path_arg("--tls-key", &key_path));
    let server = start_with(args);
    let addr = server.addr();

    call(addr, options(Some(&ca.pem), None))
        .await
        .expect("the right CA passes");
    // A whole session over TLS, streaming included.
    let client = Client::connect_with(addr, options(Some(&ca.pem), None))
        .await
        .expect("connect");
    let session = client
        .create_session(SessionOptions::new("paper-crossing", 2))
        .await
        .expect("create");
    session.reset(None, &[]).await.expect("reset");
    let actions = vec![0.0; session.shape().action_len()];
    session.step(&actions).await.expect("step");
    session.stream().step(&actions).await.expect("stream step");

    let other = Ca::new("another CA");
    let wrong = call(addr, options(Some(&other.pem), None)).await;
    assert!(matches!(wrong, Err(ClientError::Transport(_))), "{wrong:?}");
    let plaintext = call(addr, options(None, None)).await;
    assert!(
        plaintext.is_err(),
        "a plaintext client must not get through"
    );

    // The probe, as a HEALTHCHECK runs it.
    let ca_arg = ca_path.display().to_string();
    assert!(probe(&["--addr", addr, "--tls-ca", &ca_arg]));
    assert!(
        !probe(&["--addr", addr, "--timeout", "2"]),
        "plaintext probe"
    );
    let other_path = dir.write("other.pem", &other.pem);
    assert!(!probe(&[
        "--addr",
        addr,
        "--tls-ca",
        &other_path.display().to_string()
    ]));
}

#[tokio::test]
async fn mutual_tls_needs_a_client_certificate_from_the_client_ca() {
    let dir = TempDir::new("mtls");
    let server_ca = Ca::new("server CA");
    let client_ca = Ca::new("client CA");
    let (cert, key) = server_ca.issue(&["127.0.0.1"]);
    let mut args = Vec::new();
    args.extend(path_arg("--tls-cert", &dir.write("s.pem", &cert)));
    args.extend(path_arg("--tls-key", &dir.write("s.key", &key)));
    args.extend(path_arg(
        "--tls-client-ca",
        &dir.write("cca.pem", &client_ca.pem),
    ));
    let server = start_with(args);
    let addr = server.addr();

    let good = client_ca.issue(&["trainer"]);
    let mut with_identity = options(Some(&server_ca.pem), None);
    with_identity.tls_identity = Some((good.0.into_bytes(), good.1.into_bytes()));
    call(addr, with_identity)
        .await
        .expect("a certificate from the client CA passes");

    let without = call(addr, options(Some(&server_ca.pem), None)).await;
    assert!(without.is_err(), "no client certificate: {without:?}");

    let stranger = server_ca.issue(&["intruder"]);
    let mut wrong_identity = options(Some(&server_ca.pem), None);
    wrong_identity.tls_identity = Some((stranger.0.into_bytes(), stranger.1.into_bytes()));
    let wrong = call(addr, wrong_identity).await;
    assert!(wrong.is_err(), "a certificate of another CA: {wrong:?}");
}

#[tokio::test]
async fn a_bearer_token_guards_the_api_but_not_health() {
    let dir = TempDir::new("token");
    let file = dir.write(
        "tokens",
        "# current, then the one being rotated out\ns3cret-1\nold-2\n",
    );
    let server = start_with(path_arg("--auth-token-file", &file).to_vec());
    let addr = server.addr();

    for token in ["s3cret-1", "old-2"] {
        call(addr, options(None, Some(token)))
            .await
            .expect("a listed token passes");
    }
    for token in [None, Some("s3cret"), Some("s3cret-1x"), Some("")] {
        let denied = call(addr, options(None, token)).await;
        assert_eq!(
            denied.as_ref().err().and_then(ClientError::code),
            Some(tonic::Code::Unauthenticated),
            "token {token:?}: {denied:?}"
        );
    }

    // Steps and streams carry the token too.
    let client = Client::connect_with(addr, options(None, Some("s3cret-1")))
        .await
        .expect("connect");
    let session = client
        .create_session(SessionOptions::new("paper-crossing", 2))
        .await
        .expect("create");
    session.reset(None, &[]).await.expect("reset");
    let actions = vec![0.0; session.shape().action_len()];
    session.step(&actions).await.expect("step");
    session.stream().step(&actions).await.expect("stream step");

    // The raw generated client without the token: UNAUTHENTICATED before the handler runs.
    let mut raw = connect(addr).await;
    let r = raw.get_spec(uav_env_proto::v1::GetSpecRequest {
        session_id: session.id().to_owned(),
    });
    assert_eq!(err(r.await).0, tonic::Code::Unauthenticated);

    // Reflection needs the token too, in both versions.
    {
        use tonic_reflection::pb::{v1, v1alpha};
        let open = channel(addr).await;
        let list = v1::server_reflection_request::MessageRequest::ListServices(String::new());
        let request = v1::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(list),
        };
        let mut client = v1::server_reflection_client::ServerReflectionClient::new(open.clone());
        let r = client
            .server_reflection_info(tokio_stream::iter(vec![request]))
            .await;
        assert_eq!(err(r).0, tonic::Code::Unauthenticated, "reflection v1");
        let list = v1alpha::server_reflection_request::MessageRequest::ListServices(String::new());
        let request = v1alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(list),
        };
        let mut client = v1alpha::server_reflection_client::ServerReflectionClient::new(open);
        let r = client
            .server_reflection_info(tokio_stream::iter(vec![request]))
            .await;
        assert_eq!(err(r).0, tonic::Code::Unauthenticated, "reflection v1alpha");
    }

    // Health stays open to probes.
    let channel = channel(addr).await;
    let status = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: "uav_env.v1.UavEnv".into(),
        })
        .await
        .expect("health without a token")
        .into_inner()
        .status();
    assert_eq!(
        status,
        tonic_health::pb::health_check_response::ServingStatus::Serving
    );
    assert!(probe(&["--addr", addr]));
}

#[tokio::test]
async fn probe_fails_without_a_serving_server() {
    let h = start(&[]).await;
    assert!(probe(&["--addr", h.server.addr()]));
    assert!(probe(&["--addr", h.server.addr(), "--service", ""]));
    assert!(!probe(&[
        "--addr",
        h.server.addr(),
        "--service",
        "no.such.Service"
    ]));
    let addr = h.server.addr().to_owned();
    drop(h);
    assert!(!probe(&["--addr", &addr, "--timeout", "2"]));
}

#[test]
fn bad_security_flags_fail_the_start() {
    let dir = TempDir::new("flags");
    let not_pem = dir.write("junk.pem", "not a certificate");
    let empty = dir.write("empty.tokens", "\n# nothing\n");
    let bin = server_binary();
    let run = |args: &[&str]| {
        Command::new(&bin)
            .args(["--port", "0"])
            .args(args)
            .output()
            .expect("run server")
    };
    let junk = not_pem.display().to_string();
    for args in [
        vec!["--tls-cert", &junk, "--tls-key", &junk],
        vec!["--tls-cert", &junk],
        vec!["--tls-key", &junk],
        vec!["--auth-token-file", "/nonexistent/tokens"],
    ] {
        let out = run(&args);
        assert!(!out.status.success(), "{args:?} started");
        assert!(out.stdout.is_empty(), "{args:?} announced an address");
    }
    let empty_arg = empty.display().to_string();
    let out = run(&["--auth-token-file", &empty_arg]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no token"));
}

#[tokio::test]
async fn full_session_ids_never_reach_the_log() {
    let log = std::env::temp_dir().join(format!("uav-env-log-{}.txt", std::process::id()));
    let file = std::fs::File::create(&log).expect("log file");
    let mut child = std::process::Command::new(server_binary())
        .args(["--port", "0", "--host", "127.0.0.1"])
        .env("RUST_LOG", "debug")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(file)
        .spawn()
        .expect("spawn");
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().expect("stdout")),
        &mut line,
    )
    .expect("announcement");
    let v: serde_json::Value = serde_json::from_str(&line).expect("json");
    let addr = v["listening"].as_str().expect("listening").to_string();
    let mut client = connect(&addr).await;
    let (id, spec) = session(&mut client, create("open", 2, 0)).await;
    client.reset(reset_all(&id)).await.expect("reset");
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    client
        .step(step_req(&id, &spec, &vec![0.5; n]))
        .await
        .expect("step");
    let attach = pb::AttachAgentRequest {
        session_id: id.clone(),
        uav: 0,
    };
    client.attach_agent(attach).await.expect("attach");
    let close = pb::CloseSessionRequest {
        session_id: id.clone(),
    };
    client.close_session(close.clone()).await.expect("close");
    // A call on the closed session fails; its id must not be logged either.
    let _ = client
        .get_spec(pb::GetSpecRequest {
            session_id: id.clone(),
        })
        .await;
    let _ = child.kill();
    let _ = child.wait();
    let text = std::fs::read_to_string(&log).expect("read log");
    let _ = std::fs::remove_file(&log);
    assert!(
        text.contains("session created"),
        "no session log lines: {text}"
    );
    assert!(text.contains(&id[..8]), "the redacted id is logged");
    assert!(
        !text.contains(&id),
        "the full session id {id} is in the log"
    );
}

/// A TLS connection to `addr` whose handshake completed (trusting `ca_pem`, offering h2), on
/// which nothing is sent: no HTTP/2 preface.
async fn silent_tls(
    addr: &str,
    ca_pem: &str,
) -> tokio_rustls::client::TlsStream<tokio::net::TcpStream> {
    use tokio_rustls::rustls::pki_types::pem::PemObject;
    use tokio_rustls::rustls::pki_types::{CertificateDer, ServerName};
    use tokio_rustls::rustls::{ClientConfig, RootCertStore};
    let mut roots = RootCertStore::empty();
    for cert in CertificateDer::pem_slice_iter(ca_pem.as_bytes()) {
        roots.add(cert.expect("CA PEM")).expect("CA");
    }
    let mut config = ClientConfig::builder()
        .with_root_certificates(roots)
        .with_no_client_auth();
    config.alpn_protocols = vec![b"h2".to_vec()];
    let tcp = tokio::net::TcpStream::connect(addr).await.expect("connect");
    tokio_rustls::TlsConnector::from(std::sync::Arc::new(config))
        .connect(ServerName::try_from("localhost").expect("name"), tcp)
        .await
        .expect("TLS handshake")
}

#[tokio::test]
async fn tls_connections_that_never_send_the_preface_are_closed_and_lock_nobody_out() {
    use tokio::io::AsyncReadExt;
    const SILENT: usize = 64;
    let dir = TempDir::new("tls-preface");
    let ca = Ca::new("uav-env test CA");
    let (cert, key) = ca.issue(&["localhost", "127.0.0.1"]);
    let mut args = vec![
        "--max-connections".to_owned(),
        SILENT.to_string(),
        "--max-connections-per-ip".to_owned(),
        "0".to_owned(),
        "--handshake-timeout".to_owned(),
        "1".to_owned(),
    ];
    args.extend(path_arg("--tls-cert", &dir.write("s.pem", &cert)));
    args.extend(path_arg("--tls-key", &dir.write("s.key", &key)));
    let server = start_with(args);
    // Every slot taken by a connection that completed its handshake and then sent nothing.
    let mut silent = Vec::with_capacity(SILENT);
    for _ in 0..SILENT {
        silent.push(silent_tls(server.addr(), &ca.pem).await);
    }
    // A real client waits in the backlog until they are closed (before: forever, since the
    // handshake timeout ended with the handshake).
    let mut patient = options(Some(&ca.pem), None);
    patient.connect_timeout = std::time::Duration::from_secs(30);
    patient.call_timeout = Some(std::time::Duration::from_secs(30));
    let started = std::time::Instant::now();
    tokio::time::timeout(
        std::time::Duration::from_secs(60),
        call(server.addr(), patient),
    )
    .await
    .expect("a new client is not served within 60 s: the silent connections hold every slot")
    .expect("a new client is served once the silent connections are closed");
    println!(
        "{SILENT} silent TLS connections: a new client was served after {:.2} s \
         (--handshake-timeout 1)",
        started.elapsed().as_secs_f64()
    );
    // Each one closed by the server (what it reads first is the server's own SETTINGS frame).
    for (k, s) in silent.iter_mut().enumerate() {
        let closed = async {
            let mut buf = [0_u8; 256];
            while let Ok(n) = s.read(&mut buf).await {
                if n == 0 {
                    break;
                }
            }
        };
        tokio::time::timeout(std::time::Duration::from_secs(10), closed)
            .await
            .unwrap_or_else(|_| panic!("silent connection {k} still open"));
    }
}
