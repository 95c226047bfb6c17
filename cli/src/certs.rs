//! `maca certs --out DIR`: a private CA, the learner's and a client's certificates, a token.
//!
//! For a run across machines: the learner serves TLS with `learner.pem`/`learner.key` and
//! checks `token`; workers trust `ca.pem` and send `token` (and, for mutual TLS, present
//! `client.pem`/`client.key`). Nothing here leaves the machine it runs on.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};

/// `maca certs`'s flags.
#[derive(Debug, Args)]
pub(crate) struct CertsArgs {
    /// Folder to write into (created if missing).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Extra names (DNS or IP) the learner's certificate is valid for, besides localhost,
    /// 127.0.0.1, ::1 and `learner` (the compose service name). Repeatable.
    #[arg(long)]
    pub(crate) name: Vec<String>,
    /// Replace files that exist (otherwise they are kept and the command fails).
    #[arg(long, conflicts_with = "if_missing")]
    pub(crate) force: bool,
    /// Do nothing (and succeed) when the folder already holds a complete set, as a container
    /// that runs at every start needs.
    #[arg(long)]
    pub(crate) if_missing: bool,
}

/// Names every learner certificate carries.
const DEFAULT_NAMES: [&str; 4] = ["localhost", "127.0.0.1", "::1", "learner"];

fn write(dir: &Path, name: &str, text: &str, secret: bool, force: bool) -> Result<()> {
    let path = dir.join(name);
    let mut o = std::fs::OpenOptions::new();
    o.write(true).mode(if secret { 0o600 } else { 0o644 });
    if force {
        o.create(true).truncate(true);
    } else {
        o.create_new(true);
    }
    let mut f = o.open(&path).with_context(|| {
        format!(
            "cannot create {} (pass --force to replace existing files)",
            path.display()
        )
    })?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

fn leaf(
    cn: &str,
    names: Vec<String>,
    usage: ExtendedKeyUsagePurpose,
    ca: &CertifiedIssuer<'_, KeyPair>,
) -> Result<(String, String)> {
    let key = KeyPair::generate()?;
    let mut p = CertificateParams::new(names).context("a certificate name is not valid")?;
    p.distinguished_name.push(DnType::CommonName, cn);
    p.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    p.extended_key_usages = vec![usage];
    let cert = p.signed_by(&key, ca)?;
    Ok((cert.pem(), key.serialize_pem()))
}

/// A CA, a learner certificate for `extra` names and the defaults, and a client certificate.
pub(crate) struct Material {
    pub(crate) ca_pem: String,
    pub(crate) learner_pem: String,
    pub(crate) learner_key: String,
    pub(crate) client_pem: String,
    pub(crate) client_key: String,
    pub(crate) names: Vec<String>,
}

pub(crate) fn generate(extra: &[String]) -> Result<Material> {
    for n in extra {
        if n.is_empty() || n.len() > 253 {
            bail!("--name '{n}' is not a host name or an IP address");
        }
    }
    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(DnType::CommonName, "maca run CA");
    ca_params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate()?)?;
    let mut names: Vec<String> = DEFAULT_NAMES.iter().map(|s| (*s).to_owned()).collect();
    names.extend(extra.iter().cloned());
    let (server_pem, server_key) = leaf(
        "maca learner",
        names.clone(),
        ExtendedKeyUsagePurpose::ServerAuth,
        &ca,
    )?;
    let (client_pem, client_key) = leaf(
        "maca worker",
        vec!["maca-worker".to_owned()],
        ExtendedKeyUsagePurpose::ClientAuth,
        &ca,
    )?;
    Ok(Material {
        ca_pem: ca.pem(),
        learner_pem: server_pem,
        learner_key: server_key,
        client_pem,
        client_key,
        names,
    })
}

/// The files `maca certs` writes.
const FILES: [&str; 6] = [
    "ca.pem",
    "learner.pem",
    "learner.key",
    "client.pem",
    "client.key",
    "token",
];

pub(crate) fn run(args: &CertsArgs) -> Result<()> {
    if args.if_missing {
        let present = FILES.iter().filter(|f| args.out.join(f).is_file()).count();
        if present == FILES.len() {
            println!("kept the certificates and token in {}", args.out.display());
            return Ok(());
        }
        if present > 0 {
            bail!(
                "{} holds only some of {}: remove them or pass --force",
                args.out.display(),
                FILES.join(", ")
            );
        }
    }
    let m = generate(&args.name)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let token = maca_transport::auth::random_hex(24)?;
    let d = &args.out;
    write(d, "ca.pem", &m.ca_pem, false, args.force)?;
    write(d, "learner.pem", &m.learner_pem, false, args.force)?;
    write(d, "learner.key", &m.learner_key, true, args.force)?;
    write(d, "client.pem", &m.client_pem, false, args.force)?;
    write(d, "client.key", &m.client_key, true, args.force)?;
    write(d, "token", &format!("{token}\n"), true, args.force)?;
    println!(
        "wrote {}/{{ca.pem, learner.pem, learner.key, client.pem, client.key, token}}; the \
         learner certificate is valid for {}",
        d.display(),
        m.names.join(", ")
    );
    Ok(())
}
