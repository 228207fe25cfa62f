//! TLS on the gRPC port: rustls (ring provider, as tonic's), with an optional client CA for
//! mutual TLS. The handshake runs in the accept loop under the handshake deadline
//! ([`crate::connections`]), with the acceptor [`TlsSettings::acceptor`] builds; tonic serves the
//! decrypted stream.
//!
//! The settings hold PEM bytes, read once at start-up, so a bad file fails the start instead of
//! the first handshake: [`TlsSettings::check`] builds the acceptor before the server announces
//! itself.

use std::path::Path;
use std::sync::Arc;

use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::server::WebPkiClientVerifier;
use tokio_rustls::rustls::{self, RootCertStore, ServerConfig};

/// Why TLS could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A certificate, key or CA file could not be read.
    #[error("cannot read the {what} `{path}`")]
    Read {
        /// Which file: certificate, key or client CA.
        what: &'static str,
        /// Its path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A PEM file holds no certificate or key, or an unreadable one.
    #[error("invalid TLS {what}: {reason}")]
    Pem {
        /// Which: certificate, private key or client CA.
        what: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The PEM data does not make a usable certificate/key pair or CA.
    #[error("invalid TLS certificate, key or client CA: {0}")]
    Invalid(String),
}

/// The server's certificate chain and key, and the CA its clients' certificates must chain to
/// when mutual TLS is on.
#[derive(Clone, PartialEq, Eq)]
pub struct TlsSettings {
    /// PEM certificate chain, leaf first.
    pub cert_pem: Vec<u8>,
    /// PEM private key (PKCS#8, PKCS#1 or SEC1).
    pub key_pem: Vec<u8>,
    /// PEM CA bundle; when set, every client must present a certificate it signed.
    pub client_ca_pem: Option<Vec<u8>>,
}

impl std::fmt::Debug for TlsSettings {
    // Never print the private key.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TlsSettings")
            .field("cert_pem", &format_args!("<{} bytes>", self.cert_pem.len()))
            .field("key_pem", &format_args!("<redacted>"))
            .field("mutual", &self.client_ca_pem.is_some())
            .finish()
    }
}

impl TlsSettings {
    /// Reads the PEM files of `--tls-cert`, `--tls-key` and `--tls-client-ca`.
    ///
    /// # Errors
    /// [`TlsError::Read`] naming the file that could not be read.
    pub fn from_files(cert: &Path, key: &Path, client_ca: Option<&Path>) -> Result<Self, TlsError> {
        let read = |what, path: &Path| {
            std::fs::read(path).map_err(|source| TlsError::Read {
                what,
                path: path.display().to_string(),
                source,
            })
        };
        Ok(Self {
            cert_pem: read("certificate", cert)?,
            key_pem: read("private key", key)?,
            client_ca_pem: client_ca.map(|p| read("client CA", p)).transpose()?,
        })
    }

    /// Whether clients must present a certificate (mutual TLS).
    #[must_use]
    pub fn is_mutual(&self) -> bool {
        self.client_ca_pem.is_some()
    }

    /// The handshake's acceptor: this certificate and key, HTTP/2 by ALPN, and with a client
    /// CA every client's certificate verified against it.
    ///
    /// # Errors
    /// [`TlsError::Pem`] naming the file's role, [`TlsError::Invalid`] with rustls' reason.
    pub fn acceptor(&self) -> Result<TlsAcceptor, TlsError> {
        // The process's provider as rustls' features choose it: ring, the one tonic's feature
        // enables (tonic's own TLS builds its configs the same way).
        let invalid = |e: rustls::Error| TlsError::Invalid(e.to_string());
        let builder = ServerConfig::builder();
        let builder = match &self.client_ca_pem {
            None => builder.with_no_client_auth(),
            Some(ca) => {
                let mut roots = RootCertStore::empty();
                let (added, _) = roots.add_parsable_certificates(certificates("client CA", ca)?);
                if added == 0 {
                    return Err(pem_error("client CA", "no usable CA certificate"));
                }
                let verifier = WebPkiClientVerifier::builder(roots.into())
                    .build()
                    .map_err(|e| TlsError::Invalid(e.to_string()))?;
                builder.with_client_cert_verifier(verifier)
            }
        };
        let key = PrivateKeyDer::from_pem_slice(&self.key_pem)
            .map_err(|e| pem_error("private key", e))?;
        let mut config = builder
            .with_single_cert(certificates("certificate", &self.cert_pem)?, key)
            .map_err(invalid)?;
        config.alpn_protocols.push(b"h2".to_vec());
        Ok(TlsAcceptor::from(Arc::new(config)))
    }

    /// Builds the TLS acceptor once, to reject unusable PEM data before serving.
    ///
    /// # Errors
    /// As [`TlsSettings::acceptor`].
    pub fn check(&self) -> Result<(), TlsError> {
        self.acceptor().map(drop)
    }
}

fn pem_error(what: &'static str, reason: impl std::fmt::Display) -> TlsError {
    TlsError::Pem {
        what,
        reason: reason.to_string(),
    }
}

/// Every certificate of PEM `pem`, at least one.
fn certificates(what: &'static str, pem: &[u8]) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let certs = CertificateDer::pem_slice_iter(pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| pem_error(what, e))?;
    if certs.is_empty() {
        return Err(pem_error(what, "no certificate in the file"));
    }
    Ok(certs)
}
