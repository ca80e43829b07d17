//! DDS Security from the ROS 2 environment, as rcl reads it:
//! `ROS_SECURITY_ENABLE=true`, `ROS_SECURITY_KEYSTORE` (an SROS2 keystore,
//! e.g. from `ftc keystore`), `ROS_SECURITY_ENCLAVE` (default `/`) and
//! `ROS_SECURITY_STRATEGY` (`Enforce`, or `Permissive`, the default: a
//! node whose enclave is missing runs without security, as in rcl). The
//! enclave's files are checked before the participant is made, so that a
//! node without valid credentials stops with an error naming what is
//! missing, before it joins the graph. With the `security` feature they
//! are also verified ([`invalid_credentials`], the `openssl` crate, which
//! RustDDS's security uses too): the certificate's dates and its signature
//! by the identity CA, the key against the certificate, the governance and
//! permissions signed by the permissions CA, and the permissions'
//! `<validity>`; RustDDS checks none of the dates. RustDDS's built-in
//! plugins (authentication PKI-DH, access control, AES-GCM) do the rest.

use std::path::{Path, PathBuf};

/// The files of an enclave, by their sros2 names.
pub const ENCLAVE_FILES: [&str; 6] = [
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
];

/// What the environment asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Security {
    /// The enclave's directory: `<keystore>/enclaves/<enclave>`.
    pub dir: PathBuf,
    pub enclave: String,
    pub enforce: bool,
}

/// The ROS environment variables of DDS Security.
pub const ENV: [&str; 4] = [
    "ROS_SECURITY_ENABLE",
    "ROS_SECURITY_KEYSTORE",
    "ROS_SECURITY_ENCLAVE",
    "ROS_SECURITY_STRATEGY",
];

/// The environment of a node of enclave `enclave` in `keystore`, Enforce.
pub fn env_for(keystore: &Path, enclave: &str) -> [(&'static str, String); 4] {
    [
        (ENV[0], "true".to_string()),
        (ENV[1], keystore.display().to_string()),
        (ENV[2], enclave.to_string()),
        (ENV[3], "Enforce".to_string()),
    ]
}

/// The security settings of the environment (`get`: a variable's value);
/// None when `ROS_SECURITY_ENABLE` is not `true`.
pub fn from_env(get: &dyn Fn(&str) -> Option<String>) -> Result<Option<Security>, String> {
    if get("ROS_SECURITY_ENABLE").is_none_or(|v| v.trim() != "true") {
        return Ok(None);
    }
    let enforce = match get("ROS_SECURITY_STRATEGY").as_deref().map(str::trim) {
        None | Some("") | Some("Permissive") => false,
        Some("Enforce") => true,
        Some(s) => {
            return Err(format!(
                "ROS_SECURITY_STRATEGY '{s}' is not Enforce or Permissive"
            ))
        }
    };
    let keystore = match get("ROS_SECURITY_KEYSTORE") {
        Some(k) if !k.trim().is_empty() => PathBuf::from(k.trim()),
        _ => {
            return Err(
                "ROS_SECURITY_ENABLE=true but ROS_SECURITY_KEYSTORE is not set (an SROS2 \
                 keystore, e.g. from `ftc keystore SCENARIO --out DIR`)"
                    .to_string(),
            )
        }
    };
    let enclave = get("ROS_SECURITY_ENCLAVE")
        .filter(|e| !e.trim().is_empty())
        .unwrap_or_else(|| "/".to_string());
    if !enclave.starts_with('/') || enclave.contains("..") {
        return Err(format!(
            "ROS_SECURITY_ENCLAVE '{enclave}' is not an absolute enclave name such as /follower_1/agent"
        ));
    }
    let dir = keystore
        .join("enclaves")
        .join(enclave.trim_start_matches('/'));
    Ok(Some(Security {
        dir,
        enclave,
        enforce,
    }))
}

/// The enclave's files that are missing or unreadable (empty: all there).
pub fn missing_files(dir: &Path) -> Vec<String> {
    ENCLAVE_FILES
        .iter()
        .filter(|f| std::fs::metadata(dir.join(f)).map_or(true, |m| !m.is_file() || m.len() == 0))
        .map(|f| f.to_string())
        .collect()
}

/// What is wrong with an enclave whose files are all there (empty: its
/// credentials are valid now), each naming the file: its certificate
/// (`cert.pem`) expired or not valid yet, not signed by the identity CA
/// (`identity_ca.cert.pem`), or not matching `key.pem`; a CA certificate
/// out of its dates; `governance.p7s` or `permissions.p7s` not signed by
/// the permissions CA (`permissions_ca.cert.pem`); the permissions'
/// `<validity>` over or not begun. Without the `security` feature nothing
/// is checked here (the files' presence only, [`missing_files`]): such a
/// build cannot join a secure graph anyway ([`configure`]).
pub fn invalid_credentials(dir: &Path) -> Vec<String> {
    #[cfg(feature = "security")]
    {
        verify::enclave(dir)
    }
    #[cfg(not(feature = "security"))]
    {
        let _ = dir;
        Vec::new()
    }
}

/// `openssl ARGS` (the command-line tool) in `dir`; its stderr in the
/// error. What `ftc keystore` makes keystores with, and the tests their
/// altered copies.
pub fn openssl(dir: &Path, args: &[&str]) -> Result<(), String> {
    let o = std::process::Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .map_err(|e| {
            format!(
                "cannot run the openssl command-line tool ({e}); install it (Debian: apt-get install openssl)"
            )
        })?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "openssl {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

/// A new P-256 key in `dir/file` (what sros2 makes for the CA and for
/// each enclave).
pub fn new_key(dir: &Path, file: &str) -> Result<(), String> {
    let args = ["genpkey", "-algorithm", "EC", "-pkeyopt"];
    openssl(
        dir,
        &[&args[..], &["ec_paramgen_curve:P-256", "-out", file]].concat(),
    )
}

/// A subject for `openssl -subj`: `/CN=<name>`, the name's slashes escaped.
pub fn subject(cn: &str) -> String {
    format!("/CN={}", cn.replace('/', "\\/"))
}

/// A self-signed CA in `dir`: a new key `key` and the certificate `cert`
/// (paths relative to `dir`), common name `cn`, valid `days` days.
pub fn new_ca(dir: &Path, key: &str, cert: &str, cn: &str, days: u32) -> Result<(), String> {
    new_key(dir, key)?;
    let (days, subj) = (days.to_string(), subject(cn));
    openssl(
        dir,
        &[
            "req",
            "-x509",
            "-new",
            "-key",
            key,
            "-sha256",
            "-days",
            &days,
            "-subj",
            &subj,
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-out",
            cert,
        ],
    )
}

/// Signs `xml` (in `dir`) as S/MIME with the CA `cert`/`key`, as sros2
/// does (clear text): `p7s` next to it.
pub fn smime_sign(dir: &Path, cert: &Path, key: &Path, xml: &str, p7s: &str) -> Result<(), String> {
    let (cert, key) = (cert.display().to_string(), key.display().to_string());
    openssl(
        dir,
        &[
            "smime", "-sign", "-text", "-in", xml, "-out", p7s, "-signer", &cert, "-inkey", &key,
        ],
    )
}

#[cfg(feature = "security")]
mod verify {
    use std::path::Path;

    use openssl::asn1::{Asn1Time, Asn1TimeRef};
    use openssl::pkcs7::{Pkcs7, Pkcs7Flags};
    use openssl::pkey::PKey;
    use openssl::stack::Stack;
    use openssl::x509::store::X509StoreBuilder;
    use openssl::x509::X509;

    /// OpenSSL's first error, as a short reason.
    fn reason(e: openssl::error::ErrorStack) -> String {
        e.errors()
            .first()
            .and_then(|e| e.reason().map(str::to_string))
            .unwrap_or_else(|| e.to_string())
    }

    fn read(dir: &Path, f: &str) -> Result<Vec<u8>, String> {
        std::fs::read(dir.join(f)).map_err(|e| format!("{f}: {e}"))
    }

    fn cert(dir: &Path, f: &str) -> Result<X509, String> {
        let b = read(dir, f)?;
        X509::from_pem(&b).map_err(|e| format!("{f} is not a PEM certificate ({})", reason(e)))
    }

    /// `what` (a file, or a file's `<validity>`) valid at `now`.
    fn dates(
        what: &str,
        not_before: &Asn1TimeRef,
        not_after: &Asn1TimeRef,
        now: &Asn1TimeRef,
        bad: &mut Vec<String>,
    ) {
        if now < not_before {
            bad.push(format!("{what} not valid before {not_before} (now {now})"));
        }
        if now > not_after {
            bad.push(format!("{what} expired at {not_after} (now {now})"));
        }
    }

    /// An xs:dateTime of the permissions (`2026-12-15T19:56:15`, UTC, as
    /// sros2 and `ftc keystore` write it, optionally with a `Z`) as an
    /// ASN.1 time.
    pub(super) fn xml_time(s: &str) -> Result<Asn1Time, String> {
        let t = s.trim();
        let t = t.strip_suffix('Z').unwrap_or(t);
        let digits: String = t
            .chars()
            .filter(|c| !matches!(c, '-' | ':' | 'T'))
            .collect();
        let shape = t.len() == 19
            && t.char_indices().all(|(i, c)| match i {
                4 | 7 => c == '-',
                10 => c == 'T',
                13 | 16 => c == ':',
                _ => c.is_ascii_digit(),
            });
        if !shape {
            return Err(format!(
                "'{s}' is not a date-time such as 2026-12-15T19:56:15"
            ));
        }
        Asn1Time::from_str(&format!("{digits}Z")).map_err(|e| format!("'{s}': {}", reason(e)))
    }

    /// Every `<tag>...</tag>` of `xml`.
    fn elements<'a>(xml: &'a str, tag: &str) -> Vec<&'a str> {
        let (open, close) = (format!("<{tag}>"), format!("</{tag}>"));
        let mut out = Vec::new();
        let mut rest = xml;
        while let Some(i) = rest.find(&open) {
            let after = &rest[i + open.len()..];
            let Some(j) = after.find(&close) else { break };
            out.push(&after[..j]);
            rest = &after[j + close.len()..];
        }
        out
    }

    /// The permissions' `<validity>` (every grant's) at `now`.
    pub(super) fn validity(xml: &str, now: &Asn1TimeRef, bad: &mut Vec<String>) {
        let (before, after) = (elements(xml, "not_before"), elements(xml, "not_after"));
        if before.is_empty() || before.len() != after.len() {
            bad.push("permissions.p7s has no <validity> with not_before and not_after".into());
            return;
        }
        for (b, a) in before.iter().zip(&after) {
            match (xml_time(b), xml_time(a)) {
                (Ok(b), Ok(a)) => dates("permissions.p7s <validity>", &b, &a, now, bad),
                (Err(e), _) | (_, Err(e)) => bad.push(format!("permissions.p7s <validity>: {e}")),
            }
        }
    }

    /// A clear-signed S/MIME document (`openssl smime -sign -text`, as
    /// sros2) verified against `ca`: its content.
    fn smime(dir: &Path, f: &str, ca: &X509) -> Result<Vec<u8>, String> {
        let b = read(dir, f)?;
        let (p7, content) =
            Pkcs7::from_smime(&b).map_err(|e| format!("{f} is not S/MIME ({})", reason(e)))?;
        let mut store = X509StoreBuilder::new().map_err(reason)?;
        store.add_cert(ca.clone()).map_err(reason)?;
        let store = store.build();
        let certs = Stack::new().map_err(reason)?;
        let mut out = Vec::new();
        p7.verify(
            &certs,
            &store,
            content.as_deref(),
            Some(&mut out),
            Pkcs7Flags::TEXT,
        )
        .map_err(|e| {
            format!(
                "{f} does not verify against permissions_ca.cert.pem ({})",
                reason(e)
            )
        })?;
        Ok(out)
    }

    pub(super) fn at(dir: &Path, now: &Asn1TimeRef) -> Vec<String> {
        let mut bad = Vec::new();
        match (cert(dir, "identity_ca.cert.pem"), cert(dir, "cert.pem")) {
            (Ok(ca), Ok(c)) => {
                dates("cert.pem", c.not_before(), c.not_after(), now, &mut bad);
                dates(
                    "identity_ca.cert.pem",
                    ca.not_before(),
                    ca.not_after(),
                    now,
                    &mut bad,
                );
                match ca.public_key().and_then(|k| c.verify(&k)) {
                    Ok(true) => {}
                    Ok(false) => bad.push(
                        "cert.pem is not signed by identity_ca.cert.pem (its signature does not \
                         verify with the CA's key)"
                            .into(),
                    ),
                    Err(e) => bad.push(format!(
                        "cert.pem: cannot check its signature by identity_ca.cert.pem ({})",
                        reason(e)
                    )),
                }
                let key = read(dir, "key.pem").and_then(|k| {
                    PKey::private_key_from_pem(&k)
                        .map_err(|e| format!("key.pem is not a PEM private key ({})", reason(e)))
                });
                match (key, c.public_key()) {
                    (Ok(k), Ok(p)) if k.public_eq(&p) => {}
                    (Ok(_), Ok(_)) => bad.push("key.pem is not the key of cert.pem".into()),
                    (Err(e), _) => bad.push(e),
                    (_, Err(e)) => bad.push(format!("cert.pem: {}", reason(e))),
                }
            }
            (a, b) => bad.extend(a.err().into_iter().chain(b.err())),
        }
        match cert(dir, "permissions_ca.cert.pem") {
            Ok(ca) => {
                dates(
                    "permissions_ca.cert.pem",
                    ca.not_before(),
                    ca.not_after(),
                    now,
                    &mut bad,
                );
                if let Err(e) = smime(dir, "governance.p7s", &ca) {
                    bad.push(e);
                }
                match smime(dir, "permissions.p7s", &ca) {
                    Ok(xml) => validity(&String::from_utf8_lossy(&xml), now, &mut bad),
                    Err(e) => bad.push(e),
                }
            }
            Err(e) => bad.push(e),
        }
        bad
    }

    pub(super) fn enclave(dir: &Path) -> Vec<String> {
        match Asn1Time::days_from_now(0) {
            Ok(now) => at(dir, &now),
            Err(e) => vec![format!("cannot read the time ({})", reason(e))],
        }
    }
}

/// What to give the participant builder: the enclave's directory, or
/// None (no security; a warning is logged when a Permissive setting has no
/// credentials).
pub fn configure(s: Option<Security>) -> Result<Option<Security>, String> {
    let Some(s) = s else { return Ok(None) };
    let missing = missing_files(&s.dir);
    let invalid = if missing.is_empty() {
        invalid_credentials(&s.dir)
    } else {
        Vec::new()
    };
    if missing.is_empty() && invalid.is_empty() {
        if !cfg!(feature = "security") {
            let e = format!(
                "DDS Security asked for (ROS_SECURITY_ENABLE=true, enclave {}) but this build \
                 has none: build with `--features ftc_rosnode/security`",
                s.enclave
            );
            return if s.enforce {
                Err(e)
            } else {
                log::warn!("{e}; running without security (ROS_SECURITY_STRATEGY=Permissive)");
                Ok(None)
            };
        }
        return Ok(Some(s));
    }
    let what = if missing.is_empty() {
        invalid.join("; ")
    } else {
        format!("missing or empty: {}", missing.join(", "))
    };
    let e = format!(
        "DDS Security: enclave {} ({}) has no valid credentials: {what}",
        s.enclave,
        s.dir.display(),
    );
    if s.enforce {
        Err(format!("{e} (ROS_SECURITY_STRATEGY=Enforce)"))
    } else {
        log::warn!("{e}; running without security (ROS_SECURITY_STRATEGY=Permissive)");
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            vars.iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    fn from(vars: &[(&str, &str)]) -> Result<Option<Security>, String> {
        from_env(&env(vars))
    }

    #[test]
    fn the_environment_as_rcl_reads_it() {
        assert_eq!(from(&[]).unwrap(), None);
        assert_eq!(from(&[("ROS_SECURITY_ENABLE", "false")]).unwrap(), None);
        let s = from(&[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", "/ks"),
            ("ROS_SECURITY_ENCLAVE", "/follower_1/agent"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
        ])
        .unwrap()
        .unwrap();
        assert_eq!(s.dir, PathBuf::from("/ks/enclaves/follower_1/agent"));
        assert!(s.enforce);
        let s = from(&[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", "/ks"),
        ])
        .unwrap()
        .unwrap();
        assert_eq!((s.enclave.as_str(), s.enforce), ("/", false));
        for bad in [
            vec![("ROS_SECURITY_ENABLE", "true")],
            vec![
                ("ROS_SECURITY_ENABLE", "true"),
                ("ROS_SECURITY_KEYSTORE", "/ks"),
                ("ROS_SECURITY_STRATEGY", "Strict"),
            ],
            vec![
                ("ROS_SECURITY_ENABLE", "true"),
                ("ROS_SECURITY_KEYSTORE", "/ks"),
                ("ROS_SECURITY_ENCLAVE", "/../x"),
            ],
        ] {
            assert!(from(&bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn missing_credentials_are_named_and_stop_an_enforcing_node() {
        let dir = std::env::temp_dir().join(format!("ftc-sec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in &ENCLAVE_FILES[..4] {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        assert_eq!(missing_files(&dir), ["governance.p7s", "permissions.p7s"]);
        let s = Security {
            dir: dir.clone(),
            enclave: "/follower_1/agent".into(),
            enforce: true,
        };
        let e = configure(Some(s.clone())).unwrap_err();
        assert!(e.contains("governance.p7s, permissions.p7s") && e.contains("/follower_1/agent"));
        let permissive = Security {
            enforce: false,
            ..s
        };
        assert_eq!(configure(Some(permissive)).unwrap(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// The checks of [`invalid_credentials`] on enclaves made here with the
/// `openssl` tool (as `ftc keystore` makes them), at chosen times.
#[cfg(all(test, feature = "security"))]
mod verify_tests {
    use super::verify::{at, validity, xml_time};
    use openssl::asn1::Asn1Time;
    use std::path::{Path, PathBuf};
    use std::process::Command;

    fn ossl(dir: &Path, args: &[&str]) {
        super::openssl(dir, args).unwrap();
    }

    /// A CA (`ca.pem`, `ca.key`, 100 days) in `dir`.
    fn ca(dir: &Path) {
        std::fs::create_dir_all(dir).unwrap();
        super::new_ca(dir, "ca.key", "ca.pem", "ca", 100).unwrap();
    }

    fn sign(dir: &Path, ca_dir: &Path, xml: &str, p7s: &str) {
        let (c, k) = (ca_dir.join("ca.pem"), ca_dir.join("ca.key"));
        super::smime_sign(dir, &c, &k, xml, p7s).unwrap();
    }

    /// `out` in `e`: the certificate of `e/r.csr` by the CA in `ca_dir`,
    /// valid 10 days.
    fn cert_by(e: &Path, ca_dir: &Path, serial: u32, out: &str) {
        let (c, k) = (ca_dir.join("ca.pem"), ca_dir.join("ca.key"));
        let serial = serial.to_string();
        ossl(
            e,
            &[
                "x509",
                "-req",
                "-in",
                "r.csr",
                "-CA",
                c.to_str().unwrap(),
                "-CAkey",
                k.to_str().unwrap(),
                "-set_serial",
                &serial,
                "-days",
                "10",
                "-out",
                out,
            ],
        );
    }

    /// An enclave in `dir/e` of the CA in `dir/ca`: certificate valid 10
    /// days, permissions' validity 20 days from `from` (an xs:dateTime).
    fn enclave(dir: &Path, from: &str, to: &str) -> PathBuf {
        let (c, e) = (dir.join("ca"), dir.join("e"));
        ca(&c);
        std::fs::create_dir_all(&e).unwrap();
        ossl(
            &e,
            &[
                "ecparam",
                "-name",
                "prime256v1",
                "-genkey",
                "-noout",
                "-out",
                "key.pem",
            ],
        );
        ossl(
            &e,
            &[
                "req",
                "-new",
                "-key",
                "key.pem",
                "-subj",
                "/CN=\\/f\\/agent",
                "-out",
                "r.csr",
            ],
        );
        let cc = c.join("ca.pem");
        cert_by(&e, &c, 7, "cert.pem");
        for f in ["identity_ca.cert.pem", "permissions_ca.cert.pem"] {
            std::fs::copy(&cc, e.join(f)).unwrap();
        }
        std::fs::write(e.join("governance.xml"), "<dds/>").unwrap();
        sign(&e, &c, "governance.xml", "governance.p7s");
        let xml = format!(
            "<permissions><grant name=\"/f/agent\"><validity><not_before>{from}</not_before>\
             <not_after>{to}</not_after></validity></grant></permissions>"
        );
        std::fs::write(e.join("permissions.xml"), xml).unwrap();
        sign(&e, &c, "permissions.xml", "permissions.p7s");
        e
    }

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ftc-verify-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn days(n: i64) -> Asn1Time {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs() as i64;
        Asn1Time::from_unix(now + n * 86_400).unwrap()
    }

    /// The permissions' dates: from a minute ago to 20 days from now.
    fn window() -> (String, String) {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs();
        (iso(now - 60), iso(now + 20 * 86_400))
    }

    fn iso(secs: u64) -> String {
        let o = Command::new("date")
            .args(["-u", "-d", &format!("@{secs}"), "+%Y-%m-%dT%H:%M:%S"])
            .output()
            .unwrap();
        String::from_utf8(o.stdout).unwrap().trim().to_string()
    }

    fn has(bad: &[String], want: &str) -> bool {
        bad.iter().any(|b| b.contains(want))
    }

    #[test]
    fn a_valid_enclave_passes_and_dates_are_checked() {
        let d = temp("dates");
        let (from, to) = window();
        let e = enclave(&d, &from, &to);
        assert_eq!(at(&e, &days(0)), Vec::<String>::new());
        // The certificate (10 days) expired, the permissions (20) not yet.
        let bad = at(&e, &days(15));
        assert!(has(&bad, "cert.pem expired at"), "{bad:?}");
        assert!(!has(&bad, "<validity>"), "{bad:?}");
        // Both, then the CA too (100 days).
        let bad = at(&e, &days(30));
        assert!(
            has(&bad, "permissions.p7s <validity> expired at"),
            "{bad:?}"
        );
        assert!(!has(&bad, "identity_ca.cert.pem expired"), "{bad:?}");
        let bad = at(&e, &days(200));
        assert!(has(&bad, "identity_ca.cert.pem expired at"), "{bad:?}");
        assert!(has(&bad, "permissions_ca.cert.pem expired at"), "{bad:?}");
        // Before any of them.
        let bad = at(&e, &days(-1));
        assert!(has(&bad, "cert.pem not valid before"), "{bad:?}");
        assert!(
            has(&bad, "permissions.p7s <validity> not valid before"),
            "{bad:?}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn signatures_of_another_ca_and_altered_documents_are_refused() {
        let d = temp("sig");
        let (from, to) = window();
        let e = enclave(&d, &from, &to);
        let other = d.join("other");
        ca(&other);
        // A certificate of another CA, for the same key.
        cert_by(&e, &other, 8, "other.pem");
        // Taken after every certificate is made: a certificate is not
        // valid before the second it was made in.
        let now = days(0);
        std::fs::copy(e.join("cert.pem"), e.join("good.pem")).unwrap();
        std::fs::copy(e.join("other.pem"), e.join("cert.pem")).unwrap();
        let bad = at(&e, &now);
        assert_eq!(
            bad,
            ["cert.pem is not signed by identity_ca.cert.pem (its signature does not verify with the CA's key)"]
        );
        std::fs::copy(e.join("good.pem"), e.join("cert.pem")).unwrap();
        // Another key.
        std::fs::copy(e.join("key.pem"), e.join("good.key")).unwrap();
        std::fs::copy(other.join("ca.key"), e.join("key.pem")).unwrap();
        assert_eq!(at(&e, &now), ["key.pem is not the key of cert.pem"]);
        std::fs::copy(e.join("good.key"), e.join("key.pem")).unwrap();
        // Permissions signed by another CA.
        sign(&e, &other, "permissions.xml", "permissions.p7s");
        let bad = at(&e, &now);
        assert!(
            bad.len() == 1
                && bad[0].starts_with(
                    "permissions.p7s does not verify against permissions_ca.cert.pem ("
                ),
            "{bad:?}"
        );
        // Signed by the CA, then altered: one grant's date moved.
        sign(&e, &d.join("ca"), "permissions.xml", "permissions.p7s");
        assert!(at(&e, &now).is_empty());
        let p7s = std::fs::read_to_string(e.join("permissions.p7s")).unwrap();
        let year = &from[..4];
        let later = (year.parse::<u32>().unwrap() + 5).to_string();
        std::fs::write(
            e.join("permissions.p7s"),
            p7s.replacen(
                &format!("<not_after>{}", &to[..4]),
                &format!("<not_after>{later}"),
                1,
            ),
        )
        .unwrap();
        let bad = at(&e, &now);
        assert!(
            bad.len() == 1 && bad[0].starts_with("permissions.p7s does not verify"),
            "{bad:?}"
        );
        // Not S/MIME, not PEM.
        std::fs::write(e.join("governance.p7s"), "x").unwrap();
        std::fs::write(e.join("cert.pem"), "x").unwrap();
        let bad = at(&e, &now);
        assert!(has(&bad, "governance.p7s is not S/MIME"), "{bad:?}");
        assert!(has(&bad, "cert.pem is not a PEM certificate"), "{bad:?}");
        let _ = std::fs::remove_dir_all(&d);
    }

    /// An invalid enclave stops an enforcing node, naming the enclave and
    /// what is wrong; a Permissive one runs without security.
    #[test]
    fn invalid_credentials_stop_an_enforcing_node_and_a_permissive_one_goes_plain() {
        let d = temp("configure");
        let (from, to) = window();
        let e = enclave(&d, &from, &to);
        let s = super::Security {
            dir: e.clone(),
            enclave: "/f/agent".into(),
            enforce: true,
        };
        assert_eq!(super::configure(Some(s.clone())).unwrap(), Some(s.clone()));
        let other = d.join("other");
        ca(&other);
        cert_by(&e, &other, 9, "cert.pem");
        let err = super::configure(Some(s.clone())).unwrap_err();
        assert!(
            err.contains("enclave /f/agent")
                && err.contains("cert.pem is not signed by identity_ca.cert.pem")
                && err.ends_with("(ROS_SECURITY_STRATEGY=Enforce)"),
            "{err}"
        );
        let permissive = super::Security {
            enforce: false,
            ..s
        };
        assert_eq!(super::configure(Some(permissive)).unwrap(), None);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn permission_dates_are_read_as_sros2_writes_them() {
        let t = xml_time("2026-12-15T19:56:15").unwrap();
        assert_eq!(t.to_string(), "Dec 15 19:56:15 2026 GMT");
        assert_eq!(
            xml_time("2026-12-15T19:56:15Z").unwrap().to_string(),
            t.to_string()
        );
        for bad in [
            "2026-12-15",
            "2026-12-15 19:56:15",
            "2026-13-15T19:56:15",
            "x",
        ] {
            assert!(xml_time(bad).is_err(), "{bad}");
        }
        let mut out = Vec::new();
        validity("<permissions/>", &t, &mut out);
        assert_eq!(
            out,
            ["permissions.p7s has no <validity> with not_before and not_after"]
        );
    }
}
