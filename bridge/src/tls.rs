//! Mutual TLS between the hosts: the PEM files of one side, checked before anything starts,
//! and the access control that makes a host's certificate its name.
//!
//! Zenoh's own TLS transport carries the link (rustls with *ring*): both sides present their
//! certificate and verify the other's against the CA (`enable_mtls`). The plant's host then
//! holds every host to the name on its certificate with Zenoh's access control: a link whose
//! certificate's common name is `far` may only publish, subscribe and hold liveliness tokens
//! under `formation/hosts/far/**`, and receives nothing of any other host. The rules are
//! enforced on the plant's side of the link, by the name the TLS handshake proved, so a `join`
//! that asks for another host's name than its certificate's gets nothing at all, not even the
//! standby role. What it asked for reaches the plant's host only as its claim
//! ([`wire::names::claim_key`]), which the supervisor compares with the certificate's name of
//! the same link to list the refusal.
//!
//! The checks here ([`check`]) read the files as rustls and webpki will: a file that is not
//! PEM, a key that is not the certificate's, or a certificate the CA did not sign is named
//! before any process starts, instead of a failed handshake later that says neither which file
//! nor why.

use std::path::{Path, PathBuf};

use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, UnixTime};
use thiserror::Error;
use wire::names;

use crate::Side;

/// The PEM files of one side of the link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The CA that signed every host's certificate.
    pub ca: PathBuf,
    /// This side's certificate (and any intermediate after it).
    pub cert: PathBuf,
    /// This side's private key.
    pub key: PathBuf,
}

/// What this side's certificate says it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// The subject's common name: the host name Zenoh's access control knows the link by.
    pub common_name: Option<String>,
    /// The DNS names of the subject alternative names.
    pub dns_names: Vec<String>,
}

impl Identity {
    /// Whether the certificate names `host` (its common name or a DNS name).
    pub fn names(&self, host: &str) -> bool {
        self.common_name.as_deref() == Some(host) || self.dns_names.iter().any(|d| d == host)
    }

    /// The name a link with this certificate has: its common name, the only one Zenoh's TLS
    /// link reports.
    pub fn link_name(&self) -> Option<&str> {
        self.common_name.as_deref()
    }
}

/// Why a side's TLS files cannot be used.
#[derive(Debug, Error)]
pub enum TlsError {
    #[error("cannot read {what} {}: {source}", path.display())]
    Read {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{what} {} holds no PEM {expected}: {reason}", path.display())]
    NotPem {
        what: &'static str,
        path: PathBuf,
        expected: &'static str,
        reason: String,
    },
    #[error("{what} {} is not an X.509 certificate: {reason}", path.display())]
    BadCertificate {
        what: &'static str,
        path: PathBuf,
        reason: String,
    },
    #[error("the key {} is not the key of the certificate {}: {reason}", key.display(), cert.display())]
    KeyMismatch {
        key: PathBuf,
        cert: PathBuf,
        reason: String,
    },
    #[error(
        "the certificate {} does not verify against the CA {} as a TLS {role}: {reason}",
        cert.display(),
        ca.display()
    )]
    NotSigned {
        cert: PathBuf,
        ca: PathBuf,
        role: &'static str,
        reason: String,
    },
}

impl TlsError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            TlsError::Read { path, .. }
            | TlsError::NotPem { path, .. }
            | TlsError::BadCertificate { path, .. } => path,
            TlsError::KeyMismatch { key, .. } => key,
            TlsError::NotSigned { cert, .. } => cert,
        }
    }
}

fn read(what: &'static str, path: &Path) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read {
        what,
        path: path.to_path_buf(),
        source,
    })
}

fn certificates(what: &'static str, path: &Path) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let bytes = read(what, path)?;
    let not_pem = |reason: String| TlsError::NotPem {
        what,
        path: path.to_path_buf(),
        expected: "certificate",
        reason,
    };
    let certs = CertificateDer::pem_slice_iter(&bytes)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| not_pem(e.to_string()))?;
    if certs.is_empty() {
        return Err(not_pem("no `BEGIN CERTIFICATE` block".into()));
    }
    Ok(certs)
}

/// Checks one side's files: the CA and the certificate are PEM X.509 certificates, the key is
/// the certificate's, and the CA signed the certificate for this side's role (a listener is
/// a TLS server, a connecting host a client); returns what the certificate names.
pub fn check(files: &TlsFiles, side: Side) -> Result<Identity, TlsError> {
    let cas = certificates("the CA", &files.ca)?;
    let chain = certificates("the certificate", &files.cert)?;
    let key_bytes = read("the key", &files.key)?;
    let key = PrivateKeyDer::from_pem_slice(&key_bytes).map_err(|e| TlsError::NotPem {
        what: "the key",
        path: files.key.clone(),
        expected: "private key",
        reason: e.to_string(),
    })?;
    let anchors = cas
        .iter()
        .map(|ca| {
            webpki::anchor_from_trusted_cert(ca).map_err(|e| TlsError::BadCertificate {
                what: "the CA",
                path: files.ca.clone(),
                reason: format!("{e:?}"),
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let end_entity =
        webpki::EndEntityCert::try_from(&chain[0]).map_err(|e| TlsError::BadCertificate {
            what: "the certificate",
            path: files.cert.clone(),
            reason: format!("{e:?}"),
        })?;
    let mismatch = |reason: String| TlsError::KeyMismatch {
        key: files.key.clone(),
        cert: files.cert.clone(),
        reason,
    };
    let signing_key = rustls::crypto::ring::sign::any_supported_type(&key)
        .map_err(|e| mismatch(e.to_string()))?;
    match rustls::sign::CertifiedKey::new(chain.clone(), signing_key).keys_match() {
        // A key whose public half *ring* cannot tell is left to the handshake.
        Ok(()) | Err(rustls::Error::InconsistentKeys(rustls::InconsistentKeys::Unknown)) => {}
        Err(e) => return Err(mismatch(e.to_string())),
    }
    let (usage, role) = match side {
        Side::Listen => (webpki::KeyUsage::server_auth(), "server (it listens)"),
        Side::Connect => (webpki::KeyUsage::client_auth(), "client (it connects)"),
    };
    end_entity
        .verify_for_usage(
            webpki::ALL_VERIFICATION_ALGS,
            &anchors,
            &chain[1..],
            UnixTime::now(),
            usage,
            None,
            None,
        )
        .map_err(|e| TlsError::NotSigned {
            cert: files.cert.clone(),
            ca: files.ca.clone(),
            role,
            reason: format!("{e:?}"),
        })?;
    identity(&chain[0]).map_err(|reason| TlsError::BadCertificate {
        what: "the certificate",
        path: files.cert.clone(),
        reason,
    })
}

/// The names a DER certificate gives its subject.
pub fn identity(der: &CertificateDer<'_>) -> Result<Identity, String> {
    use x509_parser::prelude::{FromDer as _, GeneralName, X509Certificate};
    let (_, cert) = X509Certificate::from_der(der.as_ref()).map_err(|e| e.to_string())?;
    let common_name = cert
        .subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .map(str::to_string);
    let dns_names = cert
        .subject_alternative_name()
        .map_err(|e| e.to_string())?
        .map(|san| {
            san.value
                .general_names
                .iter()
                .filter_map(|n| match n {
                    GeneralName::DNSName(d) => Some(d.to_string()),
                    _ => None,
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(Identity {
        common_name,
        dns_names,
    })
}

/// The messages a host sends and declares on its own key space.
const HOST_INGRESS: &[&str] = &[
    "put",
    "delete",
    "declare_subscriber",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// The access control of the plant's host's session over TLS, for the run's `hosts`, as
/// Zenoh's `access_control` config (JSON5).
///
/// Everything is denied but:
/// - a link whose certificate's common name is a host of the run: its own key space
///   (`formation/hosts/<name>/**`) both ways;
/// - any link the CA vouched for: the run's liveliness token (so that a refused `join` still
///   sees the run end), its claim (under [`names::CLAIMS`]) in, and the plant's own
///   subscriptions out (they say what the plant listens to, not what it hears).
pub fn access_control(hosts: &[String]) -> String {
    let list = |items: &[&str]| {
        items
            .iter()
            .map(|s| format!("\"{s}\""))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for (k, host) in hosts.iter().enumerate() {
        let space = format!("{}/{host}/**", names::HOSTS);
        rules.push(format!(
            "{{ id: \"host{k}-in\", permission: \"allow\", flows: [\"ingress\"], \
             messages: [{}], key_exprs: [\"{space}\"] }}",
            list(HOST_INGRESS)
        ));
        rules.push(format!(
            "{{ id: \"host{k}-out\", permission: \"allow\", flows: [\"egress\"], \
             messages: [\"put\", \"delete\", \"liveliness_token\"], key_exprs: [\"{space}\"] }}"
        ));
        subjects.push(format!(
            "{{ id: \"host{k}\", cert_common_names: [\"{host}\"] }}"
        ));
        policies.push(format!(
            "{{ subjects: [\"host{k}\"], rules: [\"host{k}-in\", \"host{k}-out\"] }}"
        ));
    }
    let run = names::RUN_ALIVE;
    let claims = format!("{}/**", names::CLAIMS);
    let all_hosts = format!("{}/**", names::HOSTS);
    rules.push(format!(
        "{{ id: \"member-run-in\", permission: \"allow\", flows: [\"ingress\"], \
         messages: [\"declare_liveliness_subscriber\", \"liveliness_query\"], key_exprs: [\"{run}\"] }}"
    ));
    rules.push(format!(
        "{{ id: \"member-run-out\", permission: \"allow\", flows: [\"egress\"], \
         messages: [\"liveliness_token\"], key_exprs: [\"{run}\"] }}"
    ));
    rules.push(format!(
        "{{ id: \"member-claim\", permission: \"allow\", flows: [\"ingress\"], \
         messages: [\"liveliness_token\"], key_exprs: [\"{claims}\"] }}"
    ));
    rules.push(format!(
        "{{ id: \"member-interests\", permission: \"allow\", flows: [\"egress\"], \
         messages: [\"declare_subscriber\", \"declare_liveliness_subscriber\", \"liveliness_query\"], \
         key_exprs: [\"{all_hosts}\", \"{claims}\"] }}"
    ));
    subjects.push("{ id: \"member\" }".to_string());
    policies.push(
        "{ subjects: [\"member\"], rules: [\"member-run-in\", \"member-run-out\", \
         \"member-claim\", \"member-interests\"] }"
            .to_string(),
    );
    format!(
        "{{ enabled: true, default_permission: \"deny\", rules: [{}], subjects: [{}], policies: [{}] }}",
        rules.join(", "),
        subjects.join(", "),
        policies.join(", ")
    )
}
