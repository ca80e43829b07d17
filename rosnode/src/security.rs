//! DDS Security from the ROS 2 environment, as rcl reads it:
//! `ROS_SECURITY_ENABLE=true`, `ROS_SECURITY_KEYSTORE` (an SROS2 keystore,
//! e.g. from `ftc keystore`), `ROS_SECURITY_ENCLAVE` (default `/`) and
//! `ROS_SECURITY_STRATEGY` (`Enforce`, or `Permissive`, the default: a
//! node whose enclave is missing runs without security, as in rcl). The
//! enclave's files are checked before the participant is made, so that a
//! node without valid credentials stops with an error naming what is
//! missing, before it joins the graph. RustDDS's built-in plugins
//! (authentication PKI-DH, access control, AES-GCM) do the rest.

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

/// What to give the participant builder: the enclave's directory, or
/// None (no security; a warning is logged when a Permissive setting has no
/// credentials).
pub fn configure(s: Option<Security>) -> Result<Option<Security>, String> {
    let Some(s) = s else { return Ok(None) };
    let missing = missing_files(&s.dir);
    if missing.is_empty() {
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
    let e = format!(
        "DDS Security: enclave {} ({}) has no valid credentials: missing or empty: {}",
        s.enclave,
        s.dir.display(),
        missing.join(", ")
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
