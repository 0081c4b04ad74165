//! [`TlsConfig`]: optional TLS (rustls, through tonic's `tls-ring` feature) from PEM files.

use std::path::{Path, PathBuf};

use tonic::transport::{Certificate, ClientTlsConfig, Identity, ServerTlsConfig};

use crate::error::RpcError;

/// TLS from PEM files. A server uses TLS when `cert` and `key` are set; a client uses TLS
/// (`https://`) for every connection when `ca` is set. A process that both serves and connects
/// (the learner) sets all three; plaintext on one side and TLS on the other is possible too.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// Servers: certificate chain, PEM.
    pub cert: Option<PathBuf>,
    /// Servers: private key of `cert`, PEM.
    pub key: Option<PathBuf>,
    /// Clients: the CA certificate(s) servers are verified against, PEM.
    pub ca: Option<PathBuf>,
    /// Clients: the name the server certificate must carry (default: the host of the address).
    pub domain: Option<String>,
}

fn read(path: &Path, what: &str) -> Result<Vec<u8>, RpcError> {
    std::fs::read(path)
        .map_err(|e| RpcError::Tls(format!("cannot read the {what} {}: {e}", path.display())))
}

impl TlsConfig {
    /// The server side, if `cert` and `key` are set (one without the other is an error).
    pub fn server(&self) -> Result<Option<ServerTlsConfig>, RpcError> {
        match (&self.cert, &self.key) {
            (None, None) => Ok(None),
            (Some(cert), Some(key)) => {
                let identity =
                    Identity::from_pem(read(cert, "certificate")?, read(key, "private key")?);
                Ok(Some(ServerTlsConfig::new().identity(identity)))
            }
            _ => Err(RpcError::Tls(
                "a TLS server needs both tls.cert and tls.key".into(),
            )),
        }
    }

    /// The client side, if `ca` is set.
    pub fn client(&self) -> Result<Option<ClientTlsConfig>, RpcError> {
        let Some(ca) = &self.ca else {
            return Ok(None);
        };
        let mut c = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca, "CA")?));
        if let Some(d) = &self.domain {
            c = c.domain_name(d.clone());
        }
        Ok(Some(c))
    }
}
