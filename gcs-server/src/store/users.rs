//! Users and their tokens: who may sign in, with which role, and the
//! sessions and bearer tokens they hold (kept as SHA-256 digests, never the
//! token itself, each with its expiry).

use rusqlite::{params, OptionalExtension};
use serde::Serialize;

use super::{now, Result, Store, StoreError};

#[derive(Debug, Clone, Serialize)]
pub struct UserRow {
    pub id: i64,
    pub name: String,
    pub role: String,
    #[serde(skip)]
    pub password_hash: String,
}

impl UserRow {
    /// A user from a row of `id, name, role, password_hash`.
    fn read(r: &rusqlite::Row<'_>) -> rusqlite::Result<Self> {
        Ok(Self {
            id: r.get(0)?,
            name: r.get(1)?,
            role: r.get(2)?,
            password_hash: r.get(3)?,
        })
    }
}

impl Store {
    pub fn add_user(&mut self, name: &str, role: &str, password_hash: &str) -> Result<i64> {
        let exists: bool = self.conn.query_row(
            "SELECT EXISTS (SELECT 1 FROM users WHERE name = ?1)",
            [name],
            |r| r.get(0),
        )?;
        if exists {
            return Err(StoreError::Conflict(format!(
                "user {name:?} already exists"
            )));
        }
        self.conn.execute(
            "INSERT INTO users (name, role, password_hash, created_at) VALUES (?1, ?2, ?3, ?4)",
            params![name, role, password_hash, now()],
        )?;
        Ok(self.conn.last_insert_rowid())
    }

    pub fn user_by_name(&self, name: &str) -> Result<Option<UserRow>> {
        Ok(self
            .conn
            .query_row(
                "SELECT id, name, role, password_hash FROM users WHERE name = ?1",
                [name],
                UserRow::read,
            )
            .optional()?)
    }

    pub fn add_token(&mut self, sha256: &str, user_id: i64, kind: &str, ttl_s: i64) -> Result<()> {
        let t = now();
        // Expired tokens go as new ones come: the table holds live ones.
        self.conn
            .execute("DELETE FROM tokens WHERE expires_at <= ?1", [t])?;
        self.conn.execute(
            "INSERT INTO tokens (token_sha256, user_id, kind, created_at, expires_at)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![sha256, user_id, kind, t, t + ttl_s],
        )?;
        Ok(())
    }

    /// The user of an unexpired token.
    pub fn user_by_token(&self, sha256: &str) -> Result<Option<UserRow>> {
        Ok(self
            .conn
            .query_row(
                "SELECT u.id, u.name, u.role, u.password_hash
                 FROM tokens t JOIN users u ON u.id = t.user_id
                 WHERE t.token_sha256 = ?1 AND t.expires_at > ?2",
                params![sha256, now()],
                UserRow::read,
            )
            .optional()?)
    }

    pub fn delete_token(&mut self, sha256: &str) -> Result<()> {
        self.conn
            .execute("DELETE FROM tokens WHERE token_sha256 = ?1", [sha256])?;
        Ok(())
    }
}
