//! MAVLink 2 signing keys, read from a file (`[gcs] signing_key_file`, `[link] signing_key_file`,
//! `[sitl] signing_key_file`).
//!
//! A key file holds the 32-byte secret key as
//! * 32 raw bytes, exactly (no newline), or
//! * 64 hexadecimal characters, or
//! * base64 text of 32 bytes (standard or URL-safe alphabet, padding optional),
//!
//! surrounded by any whitespace for the text forms. Like ssh with a private key, a file that its
//! group or others may read (or write) is refused on Unix: `chmod 600 FILE`.
//!
//! The key never appears in a log: [`SigningKey`]'s `Debug` prints `SigningKey(<redacted>)`.
//! The crate shares this code between swarmctl and swarm-sitl, so both read a file the same way.

use std::path::{Path, PathBuf};

/// The 32-byte secret of MAVLink 2 signing.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

/// Why a key file was refused. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("signing key file {file}: cannot read: {source}")]
    Read {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "signing key file {file}: permissions {mode:04o} let group or others read it; \
         run `chmod 600 {file}`"
    )]
    Permissions { file: PathBuf, mode: u32 },
    #[error(
        "signing key file {file}: {reason} (expected 32 raw bytes, 64 hex characters or \
         base64 of 32 bytes)"
    )]
    Format { file: PathBuf, reason: String },
}

impl SigningKey {
    pub fn from_bytes(bytes: [u8; 32]) -> SigningKey {
        SigningKey(bytes)
    }

    /// The secret (for the MAVLink library only: never print it).
    pub fn secret(&self) -> [u8; 32] {
        self.0
    }

    /// Read and check the key file `file` (permissions first, then the format).
    pub fn load(file: &Path) -> Result<SigningKey, KeyError> {
        let read_err = |source| KeyError::Read {
            file: file.to_path_buf(),
            source,
        };
        let meta = std::fs::metadata(file).map_err(read_err)?;
        check_mode(file, &meta)?;
        let bytes = std::fs::read(file).map_err(read_err)?;
        SigningKey::parse(&bytes).map_err(|reason| KeyError::Format {
            file: file.to_path_buf(),
            reason,
        })
    }

    /// Parse the contents of a key file; the error says what is wrong (never the key).
    pub fn parse(bytes: &[u8]) -> Result<SigningKey, String> {
        if bytes.len() == 32 {
            let mut k = [0u8; 32];
            k.copy_from_slice(bytes);
            return Ok(SigningKey(k));
        }
        let text = std::str::from_utf8(bytes)
            .map_err(|_| format!("{} bytes of binary data", bytes.len()))?
            .trim();
        if text.is_empty() {
            return Err("the file is empty".into());
        }
        if text.len() == 64 && text.bytes().all(|b| b.is_ascii_hexdigit()) {
            let mut k = [0u8; 32];
            for (i, pair) in text.as_bytes().chunks(2).enumerate() {
                k[i] = (hex_digit(pair[0]) << 4) | hex_digit(pair[1]);
            }
            return Ok(SigningKey(k));
        }
        let decoded = base64_decode(text).ok_or_else(|| {
            format!(
                "{} characters that are neither 64 hex digits nor base64",
                text.len()
            )
        })?;
        let k: [u8; 32] = decoded
            .as_slice()
            .try_into()
            .map_err(|_| format!("base64 text of {} bytes, not 32", decoded.len()))?;
        Ok(SigningKey(k))
    }
}

/// Refuse a file its group or others may access (Unix); elsewhere there is nothing to check.
#[cfg(unix)]
fn check_mode(file: &Path, meta: &std::fs::Metadata) -> Result<(), KeyError> {
    use std::os::unix::fs::PermissionsExt;
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(KeyError::Permissions {
            file: file.to_path_buf(),
            mode,
        });
    }
    Ok(())
}

#[cfg(not(unix))]
fn check_mode(_file: &Path, _meta: &std::fs::Metadata) -> Result<(), KeyError> {
    Ok(())
}

fn hex_digit(b: u8) -> u8 {
    match b {
        b'0'..=b'9' => b - b'0',
        b'a'..=b'f' => b - b'a' + 10,
        _ => b - b'A' + 10,
    }
}

/// Decode base64 (standard `+/` or URL-safe `-_` alphabet, `=` padding optional); `None` on any
/// other character, misplaced padding or an impossible length.
fn base64_decode(text: &str) -> Option<Vec<u8>> {
    let body = text.trim_end_matches('=');
    if text.len() - body.len() > 2 || body.len() % 4 == 1 {
        return None;
    }
    let mut out = Vec::with_capacity(body.len() * 3 / 4);
    let mut acc = 0u32;
    let mut bits = 0u32;
    for c in body.bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            _ => return None,
        };
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: [u8; 32] = [
        0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
        25, 26, 27, 28, 29, 30, 0xff,
    ];
    const HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1eff";
    /// `base64.b64encode(bytes(KEY))` in Python.
    const B64: &str = "AAECAwQFBgcICQoLDA0ODxAREhMUFRYXGBkaGxwdHv8=";

    fn file_with(name: &str, contents: &[u8], mode: u32) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("swarm-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, contents).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        }
        #[cfg(not(unix))]
        let _ = mode;
        p
    }

    #[test]
    fn raw_hex_and_base64_give_the_same_key() {
        assert_eq!(SigningKey::parse(&KEY).unwrap().secret(), KEY);
        let hex = format!("  {HEX}\n");
        assert_eq!(SigningKey::parse(hex.as_bytes()).unwrap().secret(), KEY);
        let upper = HEX.to_uppercase();
        assert_eq!(SigningKey::parse(upper.as_bytes()).unwrap().secret(), KEY);
        let b64 = format!("{B64}\r\n");
        assert_eq!(SigningKey::parse(b64.as_bytes()).unwrap().secret(), KEY);
        let unpadded = B64.trim_end_matches('=');
        assert_eq!(
            SigningKey::parse(unpadded.as_bytes()).unwrap().secret(),
            KEY
        );
        for (name, body, mode) in [
            ("raw.key", KEY.to_vec(), 0o600),
            ("hex.key", hex.into_bytes(), 0o400),
            ("b64.key", b64.into_bytes(), 0o600),
        ] {
            let p = file_with(name, &body, mode);
            assert_eq!(SigningKey::load(&p).unwrap().secret(), KEY, "{name}");
        }
    }

    #[test]
    fn bad_lengths_and_characters_are_refused() {
        let short_hex = &HEX[..62];
        let e = SigningKey::parse(short_hex.as_bytes()).unwrap_err();
        assert!(e.contains("base64 text of"), "{e}");
        // base64 of 31 bytes.
        let e = SigningKey::parse(b"AAECAwQFBgcICQoLDA0ODxAREhMUFRYXGBkaGxwdHg==").unwrap_err();
        assert!(e.contains("31 bytes, not 32"), "{e}");
        let e = SigningKey::parse(b"not a key!").unwrap_err();
        assert!(e.contains("neither"), "{e}");
        assert!(SigningKey::parse(b" \n").unwrap_err().contains("empty"));
        assert!(SigningKey::parse(&[0xff; 33])
            .unwrap_err()
            .contains("33 bytes"));
        assert!(SigningKey::parse(&KEY[..31]).is_err());

        let p = file_with("short.key", b"abcd", 0o600);
        let e = SigningKey::load(&p).unwrap_err().to_string();
        assert!(e.contains("short.key") && e.contains("64 hex"), "{e}");
        let missing = p.with_file_name("missing.key");
        let e = SigningKey::load(&missing).unwrap_err();
        assert!(matches!(e, KeyError::Read { .. }));
        assert!(e.to_string().contains("missing.key"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn a_key_others_can_read_is_refused() {
        for mode in [0o644, 0o640, 0o604, 0o660] {
            let p = file_with(&format!("open{mode:o}.key"), HEX.as_bytes(), mode);
            let e = SigningKey::load(&p).unwrap_err();
            assert!(matches!(e, KeyError::Permissions { mode: m, .. } if m == mode));
            let s = e.to_string();
            assert!(
                s.contains(&format!("{mode:04o}")) && s.contains("chmod 600") && s.contains(".key"),
                "{s}"
            );
        }
    }

    #[test]
    fn debug_never_shows_the_key() {
        let k = SigningKey::from_bytes([0xab; 32]);
        let d = format!("{k:?} {:?}", Some(k.clone()));
        assert!(!d.contains("ab") && !d.contains("171"), "{d}");
        assert!(d.contains("redacted"));
    }
}
