//! `supervisor certs --out DIR --hosts plant,far,near`: a CA and one certificate per host, so
//! that a swarm is one command away from mutual TLS.
//!
//! Each host's certificate names the host twice, as its subject's common name (the name
//! Zenoh's TLS link reports and its access control checks) and as a DNS subject alternative
//! name (what TLS clients compare), and is good both as a TLS server's and a client's: a Zenoh
//! peer is either, the plant's host listening and every other host connecting. Keys are ECDSA
//! P-256 (*ring*, as the link), written `0600`. Nothing is overwritten: a new CA would orphan
//! every certificate already handed out.

use std::io::Write as _;
use std::os::unix::fs::OpenOptionsExt as _;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use clap::Args;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use scenario::hosts::check_host_name;

use crate::run::BadInput;

#[derive(Debug, Args)]
pub struct CertsArgs {
    /// The folder to write `ca.pem`, `ca.key` and `HOST.pem`, `HOST.key` per host into (made
    /// if missing; no file in it is overwritten).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The hosts, comma-separated: the plant's host under any name (`plant`, say) and every
    /// `join --host NAME`.
    #[arg(long, value_name = "NAME,NAME", value_delimiter = ',', required = true)]
    pub hosts: Vec<String>,
    /// How long the certificates are valid, in years from the start of this one.
    #[arg(long, value_name = "YEARS", default_value_t = 10, value_parser = clap::value_parser!(u16).range(1..=100))]
    pub years: u16,
}

/// The common name of the CA's certificate.
const CA_NAME: &str = "formation swarm CA";

/// The files `certs` writes for `hosts` in `dir`: the CA's certificate and key, then each
/// host's.
pub fn files(dir: &Path, hosts: &[String]) -> Vec<PathBuf> {
    let mut files = vec![dir.join("ca.pem"), dir.join("ca.key")];
    for host in hosts {
        files.push(dir.join(format!("{host}.pem")));
        files.push(dir.join(format!("{host}.key")));
    }
    files
}

/// The current year (UTC), from the system clock.
fn this_year() -> i32 {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    // 365.2425 days a year: off by at most a day around New Year, which the validity's start
    // on January 1st absorbs.
    1970 + (secs / 31_556_952) as i32
}

fn write(path: &Path, text: &str, mode: u32) -> Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    file.write_all(text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

pub fn run(args: &CertsArgs) -> Result<()> {
    let bad = |message: String| BadInput(message.into());
    let mut hosts: Vec<String> = Vec::new();
    for host in &args.hosts {
        let host = host.trim().to_string();
        check_host_name(&host).map_err(|e| bad(format!("--hosts: {e}")))?;
        if host == "ca" {
            return Err(bad(
                "--hosts: `ca` names the CA's own files; call the host otherwise".into(),
            )
            .into());
        }
        if hosts.contains(&host) {
            return Err(bad(format!("--hosts: `{host}` is given twice")).into());
        }
        hosts.push(host);
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))
        .map_err(|e| BadInput(e.into()))?;
    let files = files(&args.out, &hosts);
    if let Some(existing) = files.iter().find(|f| f.exists()) {
        return Err(bad(format!(
            "{} exists: certs writes a new CA, which would orphan the certificates already \
             handed out; remove the old files or choose another --out",
            existing.display()
        ))
        .into());
    }
    let from = this_year();
    let validity = |params: &mut CertificateParams| {
        params.not_before = rcgen::date_time_ymd(from, 1, 1);
        params.not_after = rcgen::date_time_ymd(from + i32::from(args.years), 1, 1);
    };

    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params
        .distinguished_name
        .push(DnType::CommonName, CA_NAME);
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    validity(&mut ca_params);
    let ca_key = KeyPair::generate().context("cannot make the CA's key")?;
    let ca_cert = ca_params
        .self_signed(&ca_key)
        .context("cannot sign the CA's certificate")?;
    write(&args.out.join("ca.pem"), &ca_cert.pem(), 0o644)?;
    write(&args.out.join("ca.key"), &ca_key.serialize_pem(), 0o600)?;
    let issuer = Issuer::new(ca_params, ca_key);

    for host in &hosts {
        let mut params = CertificateParams::new(vec![host.clone()])?;
        params.distinguished_name.push(DnType::CommonName, host);
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyEncipherment,
        ];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.use_authority_key_identifier_extension = true;
        validity(&mut params);
        let key = KeyPair::generate().with_context(|| format!("cannot make {host}'s key"))?;
        let cert = params
            .signed_by(&key, &issuer)
            .with_context(|| format!("cannot sign {host}'s certificate"))?;
        write(&args.out.join(format!("{host}.pem")), &cert.pem(), 0o644)?;
        write(
            &args.out.join(format!("{host}.key")),
            &key.serialize_pem(),
            0o600,
        )?;
    }
    let dir = args.out.display();
    eprintln!(
        "note: wrote {dir}/ca.pem (and its key ca.key: keep it off the hosts) and a certificate \
         and key per host: {}",
        hosts
            .iter()
            .map(|h| format!("{h}.pem {h}.key"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt as _;

    use clap::Parser as _;
    use x509_parser::prelude::{FromDer as _, GeneralName, X509Certificate};

    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        certs: CertsArgs,
    }

    fn certs(dir: &Path, hosts: &str) -> Result<()> {
        let cli = Cli::try_parse_from([
            "certs",
            "--out",
            &dir.display().to_string(),
            "--hosts",
            hosts,
        ])
        .unwrap();
        run(&cli.certs)
    }

    fn der(path: &Path) -> Vec<u8> {
        let text = std::fs::read(path).unwrap();
        let (label, der) = pem_block(&text);
        assert_eq!(label, "CERTIFICATE", "{}", path.display());
        der
    }

    /// The one PEM block of a file, read by x509-parser's own PEM reader.
    fn pem_block(text: &[u8]) -> (String, Vec<u8>) {
        let (_, pem) = x509_parser::pem::parse_x509_pem(text).unwrap();
        (pem.label, pem.contents)
    }

    #[test]
    fn certs_writes_a_ca_and_a_certificate_per_host_that_name_it_and_chain_to_the_ca() {
        let dir = std::env::temp_dir().join(format!("certs-test-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        certs(&dir, "plant,far,near").unwrap();
        let hosts = ["plant".to_string(), "far".to_string(), "near".to_string()];
        for file in files(&dir, &hosts) {
            let mode = std::fs::metadata(&file).unwrap().permissions().mode() & 0o777;
            let is_key = file.extension().is_some_and(|e| e == "key");
            assert_eq!(
                mode,
                if is_key { 0o600 } else { 0o644 },
                "{}",
                file.display()
            );
        }
        let ca_der = der(&dir.join("ca.pem"));
        let (_, ca) = X509Certificate::from_der(&ca_der).unwrap();
        assert!(ca.is_ca());
        let ca_cn = ca.subject().iter_common_name().next().unwrap();
        assert_eq!(ca_cn.as_str().unwrap(), CA_NAME);
        for host in &hosts {
            let cert_der = der(&dir.join(format!("{host}.pem")));
            let (_, cert) = X509Certificate::from_der(&cert_der).unwrap();
            let cn = cert.subject().iter_common_name().next().unwrap();
            assert_eq!(cn.as_str().unwrap(), host);
            let san = cert.subject_alternative_name().unwrap().unwrap();
            assert_eq!(
                san.value.general_names,
                vec![GeneralName::DNSName(host.as_str())]
            );
            let eku = cert.extended_key_usage().unwrap().unwrap().value;
            assert!(eku.server_auth && eku.client_auth, "{host}: {eku:?}");
            assert!(!cert.is_ca());
            // Signed by the CA, as x509-parser verifies the signature with the CA's key.
            cert.verify_signature(Some(ca.public_key())).unwrap();
            assert_eq!(cert.issuer(), ca.subject());
            let (label, _) = pem_block(&std::fs::read(dir.join(format!("{host}.key"))).unwrap());
            assert_eq!(label, "PRIVATE KEY");
            // And as the link will take them: rustls, webpki, both roles.
            let files = bridge::tls::TlsFiles {
                ca: dir.join("ca.pem"),
                cert: dir.join(format!("{host}.pem")),
                key: dir.join(format!("{host}.key")),
            };
            for side in [bridge::config::Side::Listen, bridge::config::Side::Connect] {
                let id = bridge::tls::check(&files, side).unwrap();
                assert_eq!(id.link_name(), Some(host.as_str()));
                assert!(id.names(host));
            }
        }
        // Another host's key is not this certificate's.
        let crossed = bridge::tls::TlsFiles {
            ca: dir.join("ca.pem"),
            cert: dir.join("far.pem"),
            key: dir.join("near.key"),
        };
        let e = bridge::tls::check(&crossed, bridge::config::Side::Connect).unwrap_err();
        assert!(e.to_string().contains("near.key"), "{e}");
        // Nothing is overwritten.
        let again = certs(&dir, "far").unwrap_err();
        assert!(again.to_string().contains("exists"), "{again}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_certificate_of_another_ca_is_named_as_not_signed() {
        let base = std::env::temp_dir().join(format!("certs-other-{}", std::process::id()));
        std::fs::remove_dir_all(&base).ok();
        certs(&base.join("a"), "far").unwrap();
        certs(&base.join("b"), "far").unwrap();
        let files = bridge::tls::TlsFiles {
            ca: base.join("a/ca.pem"),
            cert: base.join("b/far.pem"),
            key: base.join("b/far.key"),
        };
        let e = bridge::tls::check(&files, bridge::config::Side::Connect).unwrap_err();
        assert!(
            matches!(e, bridge::tls::TlsError::NotSigned { .. })
                && e.to_string().contains("b/far.pem"),
            "{e}"
        );
        let not_pem = bridge::tls::TlsFiles {
            ca: base.join("a/far.key"),
            ..files
        };
        let e = bridge::tls::check(&not_pem, bridge::config::Side::Connect).unwrap_err();
        assert!(e.to_string().contains("a/far.key"), "{e}");
        assert!(certs(&base.join("c"), "far,far").is_err());
        assert!(certs(&base.join("c"), "ca").is_err());
        std::fs::remove_dir_all(&base).ok();
    }
}
