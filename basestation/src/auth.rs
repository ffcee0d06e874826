//! Operator accounts, argon2 password checks and cookie sessions.
//!
//! Accounts come from the config file with argon2 PHC hashes; `demine demo`
//! creates the demo operator from `--operator-password`. Sessions are random
//! 128-bit tokens held in memory: a restart logs everyone out, which is the
//! safe direction.

use std::collections::HashMap;
use std::sync::Mutex;

use argon2::Argon2;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use serde::{Deserialize, Serialize};

/// What an account may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Sees everything, changes nothing.
    Viewer,
    /// Decides targets, sends missions and robot commands.
    Operator,
    /// Everything an operator can, plus administration.
    Admin,
}

/// One account from the config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Account {
    pub username: String,
    pub role: Role,
    /// argon2 PHC string, e.g. `$argon2id$v=19$...`.
    pub password_hash: String,
}

#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    #[error("hashing a password failed: {0}")]
    Hash(String),
    #[error("account {0}: stored password hash is not a valid argon2 PHC string")]
    BadHash(String),
}

/// Hashes a password with argon2id and a random salt.
pub fn hash_password(password: &str) -> Result<String, AuthError> {
    let mut salt_bytes = [0u8; 16];
    getrandom::fill(&mut salt_bytes).map_err(|e| AuthError::Hash(e.to_string()))?;
    let salt = SaltString::encode_b64(&salt_bytes).map_err(|e| AuthError::Hash(e.to_string()))?;
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| AuthError::Hash(e.to_string()))
}

/// The logged-in user of a request.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionUser {
    pub username: String,
    pub role: Role,
}

/// Accounts plus live sessions.
pub struct Auth {
    accounts: Vec<Account>,
    sessions: Mutex<HashMap<String, SessionUser>>,
}

impl Auth {
    /// Checks every stored hash parses, so a typo fails at start-up, not at login.
    pub fn new(accounts: Vec<Account>) -> Result<Self, AuthError> {
        for a in &accounts {
            PasswordHash::new(&a.password_hash)
                .map_err(|_| AuthError::BadHash(a.username.clone()))?;
        }
        Ok(Self {
            accounts,
            sessions: Mutex::new(HashMap::new()),
        })
    }

    /// Verifies credentials and opens a session; returns its token.
    pub fn login(&self, username: &str, password: &str) -> Option<(String, SessionUser)> {
        let account = self.accounts.iter().find(|a| a.username == username)?;
        let hash = PasswordHash::new(&account.password_hash).ok()?;
        Argon2::default()
            .verify_password(password.as_bytes(), &hash)
            .ok()?;
        let mut token_bytes = [0u8; 16];
        getrandom::fill(&mut token_bytes).ok()?;
        let token: String = token_bytes.iter().map(|b| format!("{b:02x}")).collect();
        let user = SessionUser {
            username: account.username.clone(),
            role: account.role,
        };
        self.sessions
            .lock()
            .ok()?
            .insert(token.clone(), user.clone());
        Some((token, user))
    }

    /// The user of a session token.
    pub fn session(&self, token: &str) -> Option<SessionUser> {
        self.sessions.lock().ok()?.get(token).cloned()
    }

    pub fn logout(&self, token: &str) {
        if let Ok(mut s) = self.sessions.lock() {
            s.remove(token);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn login_checks_the_password_and_keeps_the_role() {
        let auth = Auth::new(vec![
            Account {
                username: "op".into(),
                role: Role::Operator,
                password_hash: hash_password("secret").expect("hash"),
            },
            Account {
                username: "eye".into(),
                role: Role::Viewer,
                password_hash: hash_password("look").expect("hash"),
            },
        ])
        .expect("auth");
        assert!(auth.login("op", "wrong").is_none());
        assert!(auth.login("nobody", "secret").is_none());
        let (token, user) = auth.login("op", "secret").expect("login");
        assert_eq!(user.role, Role::Operator);
        assert_eq!(auth.session(&token), Some(user));
        let (_, viewer) = auth.login("eye", "look").expect("viewer login");
        assert_eq!(viewer.role, Role::Viewer);
        auth.logout(&token);
        assert!(auth.session(&token).is_none());
    }

    #[test]
    fn bad_hashes_fail_at_start() {
        let r = Auth::new(vec![Account {
            username: "x".into(),
            role: Role::Admin,
            password_hash: "plain".into(),
        }]);
        assert!(matches!(r, Err(AuthError::BadHash(_))));
    }
}
