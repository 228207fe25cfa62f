//! TLS on the gRPC port: rustls (ring provider) through tonic, with an optional client CA for
//! mutual TLS.
//!
//! The settings hold PEM bytes, read once at start-up, so a bad file fails the start instead of
//! the first handshake: [`TlsSettings::check`] builds the acceptor before the server announces
//! itself.

use std::path::Path;

use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};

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
    /// The PEM data does not make a usable certificate/key pair or CA.
    #[error("invalid TLS certificate, key or client CA")]
    Invalid(#[from] tonic::transport::Error),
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

    /// tonic's server TLS configuration.
    #[must_use]
    pub fn server_config(&self) -> ServerTlsConfig {
        let mut config =
            ServerTlsConfig::new().identity(Identity::from_pem(&self.cert_pem, &self.key_pem));
        if let Some(ca) = &self.client_ca_pem {
            config = config.client_ca_root(Certificate::from_pem(ca));
        }
        config
    }

    /// Builds the TLS acceptor once, to reject unusable PEM data before serving.
    ///
    /// # Errors
    /// [`TlsError::Invalid`] with rustls' reason.
    pub fn check(&self) -> Result<(), TlsError> {
        Server::builder().tls_config(self.server_config())?;
        Ok(())
    }
}
