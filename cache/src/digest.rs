//! Content digests: blake3 hashes shown as 64 lowercase hex characters.
//!
//! A [`Digest`] names an object (the hash of its bytes) and an entry (the engine's key, itself
//! the hash of a key document). The cache never interprets a digest beyond that.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Inputs at least this long are hashed with blake3's multithreaded `update_rayon`; below it the
/// single-threaded path is faster (blake3's documentation puts the break-even near 128 KiB).
pub(crate) const RAYON_THRESHOLD: usize = 128 * 1024;

/// A 32-byte blake3 digest.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Digest(pub [u8; 32]);

/// Hashes `bytes` with blake3, using every rayon thread for large inputs.
pub fn digest_bytes(bytes: &[u8]) -> Digest {
    let mut hasher = blake3::Hasher::new();
    if bytes.len() >= RAYON_THRESHOLD {
        hasher.update_rayon(bytes);
    } else {
        hasher.update(bytes);
    }
    Digest(*hasher.finalize().as_bytes())
}

impl Digest {
    /// The 64 lowercase hex characters of this digest.
    pub fn to_hex(&self) -> String {
        const HEX: &[u8; 16] = b"0123456789abcdef";
        let mut out = String::with_capacity(64);
        for byte in self.0 {
            out.push(HEX[usize::from(byte >> 4)] as char);
            out.push(HEX[usize::from(byte & 0xf)] as char);
        }
        out
    }
}

impl From<blake3::Hash> for Digest {
    fn from(hash: blake3::Hash) -> Self {
        Digest(*hash.as_bytes())
    }
}

impl fmt::Display for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_hex())
    }
}

impl fmt::Debug for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Digest({})", self.to_hex())
    }
}

/// Why a string is not a digest.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{text}` is not a digest (expected 64 lowercase hex characters)")]
pub struct ParseDigestError {
    /// The rejected text, cut to at most 80 characters.
    pub text: String,
}

impl FromStr for Digest {
    type Err = ParseDigestError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || ParseDigestError { text: s.chars().take(80).collect() };
        let bytes = s.as_bytes();
        if bytes.len() != 64 {
            return Err(err());
        }
        let nibble = |c: u8| match c {
            b'0'..=b'9' => Some(c - b'0'),
            b'a'..=b'f' => Some(c - b'a' + 10),
            _ => None,
        };
        let mut out = [0u8; 32];
        for (i, pair) in bytes.chunks_exact(2).enumerate() {
            let (hi, lo) = (nibble(pair[0]).ok_or_else(err)?, nibble(pair[1]).ok_or_else(err)?);
            out[i] = (hi << 4) | lo;
        }
        Ok(Digest(out))
    }
}

impl Serialize for Digest {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.to_hex())
    }
}

impl<'de> Deserialize<'de> for Digest {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_input_matches_blake3_reference() {
        // The blake3 digest of the empty input, from the blake3 specification's test vectors.
        assert_eq!(
            digest_bytes(b"").to_string(),
            "af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262"
        );
    }

    #[test]
    fn rayon_path_equals_serial_path() {
        let data: Vec<u8> = (0..3 * RAYON_THRESHOLD + 17).map(|i| (i * 31 % 251) as u8).collect();
        assert_eq!(digest_bytes(&data), Digest::from(blake3::hash(&data)));
    }

    #[test]
    fn hex_round_trips() {
        let d = digest_bytes(b"pipeline");
        let text = d.to_string();
        assert_eq!(text.len(), 64);
        assert!(text.bytes().all(|c| c.is_ascii_digit() || (b'a'..=b'f').contains(&c)));
        assert_eq!(text.parse::<Digest>().unwrap(), d);
        assert_eq!(text, blake3::hash(b"pipeline").to_hex().as_str());
    }

    #[test]
    fn rejects_bad_hex() {
        let good = digest_bytes(b"x").to_string();
        assert!(good[..63].parse::<Digest>().is_err());
        assert!(format!("{good}0").parse::<Digest>().is_err());
        assert!(good.to_uppercase().parse::<Digest>().is_err());
        assert!(format!("g{}", &good[1..]).parse::<Digest>().is_err());
        assert!("é".repeat(32).parse::<Digest>().is_err());
    }

    #[test]
    fn serde_is_a_hex_string() {
        let d = digest_bytes(b"y");
        let json = serde_json::to_string(&d).unwrap();
        assert_eq!(json, format!("\"{d}\""));
        assert_eq!(serde_json::from_str::<Digest>(&json).unwrap(), d);
        assert!(serde_json::from_str::<Digest>("\"abc\"").is_err());
        assert!(serde_json::from_str::<Digest>("12").is_err());
    }
}
