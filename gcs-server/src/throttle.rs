//! Login throttling: failed logins are counted per user name and per
//! client address over a sliding window; once either has used up its
//! failures, further attempts get a 429 with `Retry-After` before any
//! password is checked (so guessing costs the guesser time, not the
//! server argon2 work).
//!
//! Names are counted whether or not the user exists, so the throttle does
//! not tell which names are real. A correct password clears its user's
//! count (not its address's). Both maps are bounded: when one is full,
//! entries whose failures have aged out go first, then the stalest.

use std::collections::{HashMap, VecDeque};
use std::hash::Hash;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How many failures are allowed, and over how long.
#[derive(Debug, Clone)]
pub struct LoginLimits {
    /// Failed logins per user name within `window`.
    pub per_user: usize,
    /// Failed logins per client address within `window`.
    pub per_address: usize,
    pub window: Duration,
    /// Most names (and addresses) remembered at once.
    pub remembered: usize,
}

impl Default for LoginLimits {
    fn default() -> Self {
        Self {
            per_user: 5,
            per_address: 20,
            window: Duration::from_secs(15 * 60),
            remembered: 10_000,
        }
    }
}

/// The failures of one key, oldest first (at most the limit is kept).
type Failures = VecDeque<Instant>;

struct Counts<K> {
    map: HashMap<K, Failures>,
}

impl<K: Eq + Hash + Clone> Counts<K> {
    fn new() -> Self {
        Self {
            map: HashMap::new(),
        }
    }

    /// Time until `key` may try again, when its `limit` failures all lie
    /// within `window`.
    fn wait(&self, key: &K, limit: usize, window: Duration, now: Instant) -> Option<Duration> {
        let f = self.map.get(key)?;
        if f.len() < limit {
            return None;
        }
        // The oldest of the last `limit` failures leaves the window first.
        let oldest = f[f.len() - limit];
        let free_at = oldest + window;
        (free_at > now).then(|| free_at - now)
    }

    fn add(&mut self, key: &K, limit: usize, window: Duration, cap: usize, now: Instant) {
        if !self.map.contains_key(key) && self.map.len() >= cap {
            self.map
                .retain(|_, f| f.back().is_some_and(|t| now.duration_since(*t) < window));
            if self.map.len() >= cap {
                let stalest = self
                    .map
                    .iter()
                    .min_by_key(|(_, f)| f.back().copied())
                    .map(|(k, _)| k.clone());
                if let Some(k) = stalest {
                    self.map.remove(&k);
                }
            }
        }
        let f = self.map.entry(key.clone()).or_default();
        while f.front().is_some_and(|t| now.duration_since(*t) >= window) {
            f.pop_front();
        }
        f.push_back(now);
        while f.len() > limit.max(1) {
            f.pop_front();
        }
    }
}

struct State {
    users: Counts<String>,
    addresses: Counts<IpAddr>,
}

/// The throttle, shared by every login request.
pub struct Throttle {
    limits: LoginLimits,
    state: Mutex<State>,
}

/// Why a login may not be tried now.
#[derive(Debug, Clone, PartialEq)]
pub enum Refused {
    User { retry_after: Duration },
    Address { retry_after: Duration },
}

impl Refused {
    pub fn retry_after(&self) -> Duration {
        match self {
            Refused::User { retry_after } | Refused::Address { retry_after } => *retry_after,
        }
    }
}

impl Throttle {
    pub fn new(limits: LoginLimits) -> Self {
        Self {
            limits,
            state: Mutex::new(State {
                users: Counts::new(),
                addresses: Counts::new(),
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether `user` may try to log in from `address` now.
    pub fn check(&self, user: &str, address: IpAddr) -> Result<(), Refused> {
        let (l, now) = (&self.limits, Instant::now());
        let s = self.lock();
        if let Some(w) = s.addresses.wait(&address, l.per_address, l.window, now) {
            return Err(Refused::Address { retry_after: w });
        }
        if let Some(w) = s.users.wait(&user.to_string(), l.per_user, l.window, now) {
            return Err(Refused::User { retry_after: w });
        }
        Ok(())
    }

    /// Counts a failed login.
    pub fn failed(&self, user: &str, address: IpAddr) {
        let (l, now) = (&self.limits, Instant::now());
        let mut s = self.lock();
        s.users
            .add(&user.to_string(), l.per_user, l.window, l.remembered, now);
        s.addresses
            .add(&address, l.per_address, l.window, l.remembered, now);
    }

    /// A correct password: the user's failures are forgotten.
    pub fn succeeded(&self, user: &str) {
        self.lock().users.map.remove(user);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(s: &str) -> IpAddr {
        s.parse().unwrap()
    }

    #[test]
    fn users_and_addresses_are_throttled_apart_and_memory_is_bounded() {
        let t = Throttle::new(LoginLimits {
            per_user: 3,
            per_address: 5,
            window: Duration::from_secs(60),
            remembered: 4,
        });
        let a = ip("10.0.0.1");
        for _ in 0..3 {
            assert!(t.check("olga", a).is_ok());
            t.failed("olga", a);
        }
        let e = t.check("olga", a).unwrap_err();
        assert!(matches!(e, Refused::User { .. }), "{e:?}");
        assert!(e.retry_after() > Duration::from_secs(55));
        // Another name from the same address may still try, until the
        // address has used up its own failures.
        assert!(t.check("vic", a).is_ok());
        t.failed("vic", a);
        t.failed("ann", a);
        assert!(matches!(t.check("bob", a), Err(Refused::Address { .. })));
        // olga from elsewhere is still throttled by name; a success clears it.
        assert!(t.check("olga", ip("10.0.0.2")).is_err());
        t.succeeded("olga");
        assert!(t.check("olga", ip("10.0.0.2")).is_ok());
        // Never more names than remembered.
        for i in 0..100 {
            t.failed(&format!("u{i}"), ip("10.0.0.3"));
        }
        assert!(t.lock().users.map.len() <= 4);
    }
}
