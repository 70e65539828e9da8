//! Named pointers to keys ("the last key of stage S of pipeline P"), one small file each.
//!
//! A name is escaped into a file name that is valid everywhere: ASCII letters, digits, `-` and
//! `_` stay, every other byte becomes `%XX` (so `.`, `/` and `..` can never walk out of
//! `refs/`). Escaped names longer than 150 bytes keep a readable prefix and end with the blake3
//! hash of the whole name, which keeps them unique and under every file system's name limit.

const MAX_NAME: usize = 150;

/// The file name for a ref name.
pub(crate) fn escape(name: &str) -> String {
    let mut out = String::with_capacity(name.len() + 1);
    // A leading `r` keeps the file name from ever being empty or starting with `%` or `-`.
    out.push('r');
    for byte in name.bytes() {
        if byte.is_ascii_alphanumeric() || byte == b'-' || byte == b'_' {
            out.push(byte as char);
        } else {
            out.push_str(&format!("%{byte:02X}"));
        }
    }
    if out.len() > MAX_NAME {
        let hash = blake3::hash(name.as_bytes()).to_hex();
        let mut cut = MAX_NAME - 66;
        // Do not split a `%XX` escape.
        while out.as_bytes()[..cut].iter().rev().take(2).any(|&b| b == b'%') {
            cut -= 1;
        }
        out.truncate(cut);
        out.push('~');
        out.push_str(hash.as_str());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_plain_names_readable() {
        assert_eq!(escape("grasp-pg_1"), "rgrasp-pg_1");
    }

    #[test]
    fn escapes_separators_and_dots() {
        assert_eq!(escape("../x/y"), "r%2E%2E%2Fx%2Fy");
        assert_eq!(escape(""), "r");
        assert_eq!(escape("é"), "r%C3%A9");
    }

    #[test]
    fn distinct_names_give_distinct_files() {
        let names = ["a/b", "a%2Fb", "a.b", "a_b", "A_b", "a b"];
        let escaped: std::collections::BTreeSet<_> = names.iter().map(|n| escape(n)).collect();
        assert_eq!(escaped.len(), names.len());
    }

    #[test]
    fn long_names_are_bounded_and_unique() {
        let a = "p/".repeat(200) + "a";
        let b = "p/".repeat(200) + "b";
        let (ea, eb) = (escape(&a), escape(&b));
        assert!(ea.len() <= MAX_NAME, "{}", ea.len());
        assert_ne!(ea, eb);
        assert!(!ea[..ea.len() - 65].ends_with('%'));
    }
}
