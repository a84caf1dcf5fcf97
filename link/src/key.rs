//! MAVLink 2 signing keys: exactly 32 raw bytes, or 64 hexadecimal digits (with optional
//! surrounding whitespace).

use std::path::{Path, PathBuf};

/// A key file that cannot be read or does not hold a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("cannot read {}: {reason}", path.display())]
    Read { path: PathBuf, reason: String },
    #[error("{}: {reason}", path.display())]
    Malformed { path: PathBuf, reason: &'static str },
}

/// Reads a signing key file.
pub fn read_signing_key(path: &Path) -> Result<[u8; 32], KeyError> {
    let bytes = std::fs::read(path).map_err(|e| KeyError::Read {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    parse_signing_key(&bytes).map_err(|reason| KeyError::Malformed {
        path: path.to_path_buf(),
        reason,
    })
}

/// Parses a signing key from file contents (see [`read_signing_key`]).
pub fn parse_signing_key(bytes: &[u8]) -> Result<[u8; 32], &'static str> {
    let mut key = [0u8; 32];
    if bytes.len() == 32 {
        key.copy_from_slice(bytes);
        return Ok(key);
    }
    let text = std::str::from_utf8(bytes)
        .map_err(|_| "key must be 32 raw bytes or 64 hex digits")?
        .trim();
    if text.len() != 64 {
        return Err("key must be 32 raw bytes or 64 hex digits");
    }
    for (i, k) in key.iter_mut().enumerate() {
        *k = u8::from_str_radix(&text[2 * i..2 * i + 2], 16)
            .map_err(|_| "key must be 32 raw bytes or 64 hex digits")?;
    }
    Ok(key)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_files_are_read_and_their_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("fahex-link-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let hex = dir.join("hex.key");
        let key: Vec<u8> = (100..132).collect();
        let text: String = key.iter().map(|b| format!("{b:02X}")).collect();
        std::fs::write(&hex, format!("  {text}\n")).unwrap();
        assert_eq!(read_signing_key(&hex).unwrap().to_vec(), key);
        let bad = dir.join("bad.key");
        std::fs::write(&bad, b"0123").unwrap();
        let e = read_signing_key(&bad).unwrap_err().to_string();
        assert!(e.starts_with(&bad.display().to_string()), "{e}");
        assert!(
            e.ends_with("key must be 32 raw bytes or 64 hex digits"),
            "{e}"
        );
        let e = read_signing_key(&dir.join("missing.key"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("cannot read "), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
