//! Access: roles, password hashing (argon2id, PHC strings) and tokens.
//!
//! A login creates one random 256-bit token; the browser gets it as an
//! HttpOnly, SameSite=Strict cookie and scripts as a bearer token. The store
//! keeps only its SHA-256 (a token is random, so a fast hash is enough; a
//! copy of the database does not let anyone log in).

use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::Argon2;
use rand::RngCore;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Name of the session cookie.
pub const COOKIE: &str = "rowpilot_session";
/// How long a login's token lives, seconds (one working week).
pub const TOKEN_TTL_S: i64 = 7 * 24 * 3600;

/// Roles, in increasing power: each can do what the ones before it can.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Reads plants, missions, vehicles, flights, proposals.
    Viewer,
    /// Plans, uploads, sends missions and commands, decides on proposals.
    Operator,
    /// Everything (user management from the command line).
    Admin,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }

    pub fn parse(s: &str) -> Option<Role> {
        match s {
            "viewer" => Some(Role::Viewer),
            "operator" => Some(Role::Operator),
            "admin" => Some(Role::Admin),
            _ => None,
        }
    }
}

/// The argon2id PHC string of `password`, with a random salt.
pub fn hash_password(password: &str) -> String {
    let mut salt = [0u8; 16];
    rand::rng().fill_bytes(&mut salt);
    let salt = SaltString::encode_b64(&salt).expect("16 bytes is a valid salt");
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .expect("argon2 with default parameters hashes any password")
        .to_string()
}

/// A real argon2id hash of a random password, made once: what a login for
/// an unknown user is checked against, so that it costs the same time as
/// one for a known user (a hash without its hash part fails at once, and
/// the difference tells which names exist).
pub fn dummy_hash() -> &'static str {
    static DUMMY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    DUMMY.get_or_init(|| hash_password(&new_token()))
}

/// Longest password accepted at login, bytes (argon2 reads all of it).
pub const MAX_PASSWORD_BYTES: usize = 1024;

/// Whether `password` matches the PHC string `hash` (false on a malformed
/// hash, never a panic).
pub fn verify_password(hash: &str, password: &str) -> bool {
    PasswordHash::new(hash)
        .map(|h| {
            Argon2::default()
                .verify_password(password.as_bytes(), &h)
                .is_ok()
        })
        .unwrap_or(false)
}

/// A new random token, 64 hex digits.
pub fn new_token() -> String {
    let mut b = [0u8; 32];
    rand::rng().fill_bytes(&mut b);
    hex(&b)
}

/// What the store keeps of a token.
pub fn token_digest(token: &str) -> String {
    hex(&Sha256::digest(token.as_bytes()))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Checks a new user's name and password.
pub fn check_new_user(name: &str, password: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > 64 {
        return Err("user name must be 1 to 64 characters".into());
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_.@".contains(c))
    {
        return Err("user name may hold only letters, digits and - _ . @".into());
    }
    if password.chars().count() < 8 {
        return Err("password must be at least 8 characters".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_verify_and_tokens_differ() {
        let h = hash_password("correct horse");
        assert!(h.starts_with("$argon2id$"));
        assert!(verify_password(&h, "correct horse"));
        assert!(!verify_password(&h, "wrong horse"));
        assert!(!verify_password("garbage", "x"));
        let (a, b) = (new_token(), new_token());
        assert_ne!(a, b);
        assert_eq!(a.len(), 64);
        assert_eq!(token_digest(&a).len(), 64);
        assert!(Role::Viewer < Role::Operator && Role::Operator < Role::Admin);
        assert!(check_new_user("a b", "12345678").is_err());
        assert!(check_new_user("ab", "short").is_err());
        // The dummy is a complete hash: checking against it does the work.
        assert!(PasswordHash::new(dummy_hash()).unwrap().hash.is_some());
        assert!(!verify_password(dummy_hash(), "anything"));
    }
}
