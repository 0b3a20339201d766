//! Who may reach the server and who may control the robot: the host names requests may use, the
//! control token, and the throttle on wrong tokens per peer address (a guesser gets
//! [`FAILED_TOKEN_BURST`] tries at once, then one per [`FAILED_TOKEN_REFILL`]).

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Wrong tokens one peer address may offer at once ...
pub const FAILED_TOKEN_BURST: f64 = 5.0;
/// ... then one more per this long: 6 a minute, against ~2,000 handshakes a second unthrottled.
pub const FAILED_TOKEN_REFILL: Duration = Duration::from_secs(10);
/// Peer addresses remembered at most (a full bucket is forgotten first).
const REMEMBERED_PEERS: usize = 4096;

/// Who may reach the server and who may control the robot.
#[derive(Debug)]
pub struct Access {
    /// `?token=` with this value gives control.
    pub token: String,
    /// `host:port` values the `Host` header (and a browser's `Origin`) may name.
    pub hosts: Vec<String>,
    /// Wrong tokens per peer address.
    pub guesses: GuessThrottle,
}

impl Access {
    /// Access with this token under these host names.
    pub fn new(token: String, hosts: Vec<String>) -> Access {
        Access { token, hosts, guesses: GuessThrottle::default() }
    }

    /// The `Host` header names this server.
    pub fn host_allowed(&self, host: &str) -> bool {
        self.hosts.iter().any(|h| h.eq_ignore_ascii_case(host))
    }

    /// A browser's `Origin` (scheme://host:port) is the server's own.
    pub fn origin_allowed(&self, origin: &str) -> bool {
        let host = origin.strip_prefix("http://").or_else(|| origin.strip_prefix("https://"));
        host.is_some_and(|h| self.host_allowed(h))
    }

    /// Constant-time comparison with the token: the time taken does not tell how much matched.
    pub fn grants_control(&self, offered: Option<&str>) -> bool {
        let Some(offered) = offered else { return false };
        let (a, b) = (offered.as_bytes(), self.token.as_bytes());
        let mut diff = u8::from(a.len() != b.len());
        for (i, &x) in b.iter().enumerate() {
            diff |= x ^ a.get(i).copied().unwrap_or(0);
        }
        diff == 0 && !b.is_empty()
    }
}

/// A token bucket per peer address, spent by wrong tokens only.
#[derive(Debug, Default)]
pub struct GuessThrottle {
    peers: Mutex<HashMap<IpAddr, (f64, Instant)>>,
}

impl GuessThrottle {
    /// Tries left to `ip` at `now`, refilled since its last wrong token.
    fn refilled(entry: &mut (f64, Instant), now: Instant) -> f64 {
        let refill = now.duration_since(entry.1).as_secs_f64() / FAILED_TOKEN_REFILL.as_secs_f64();
        entry.0 = (entry.0 + refill).min(FAILED_TOKEN_BURST);
        entry.1 = now;
        entry.0
    }

    /// `Err(wait)`: `ip` has no tries left; its next one comes after `wait`. Checked before the
    /// token is compared, so a throttled guess learns nothing.
    pub fn check(&self, ip: IpAddr, now: Instant) -> Result<(), Duration> {
        let mut peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        let Some(entry) = peers.get_mut(&ip) else { return Ok(()) };
        let left = Self::refilled(entry, now);
        if left >= 1.0 { Ok(()) } else { Err(FAILED_TOKEN_REFILL.mul_f64(1.0 - left)) }
    }

    /// `ip` offered a wrong token at `now`.
    pub fn failed(&self, ip: IpAddr, now: Instant) {
        let mut peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        if peers.len() >= REMEMBERED_PEERS && !peers.contains_key(&ip) {
            peers.retain(|_, entry| Self::refilled(entry, now) < FAILED_TOKEN_BURST);
            if peers.len() >= REMEMBERED_PEERS {
                // Every one of them is guessing: forget an arbitrary one rather than grow.
                if let Some(any) = peers.keys().next().copied() {
                    peers.remove(&any);
                }
            }
        }
        let entry = peers.entry(ip).or_insert((FAILED_TOKEN_BURST, now));
        Self::refilled(entry, now);
        entry.0 = (entry.0 - 1.0).max(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Five wrong tokens at once, then one per 10 s; another address is not held back.
    #[test]
    fn wrong_tokens_are_throttled_per_address() {
        let throttle = GuessThrottle::default();
        let (a, b): (IpAddr, IpAddr) = ("10.0.0.1".parse().unwrap(), "10.0.0.2".parse().unwrap());
        let t0 = Instant::now();
        for _ in 0..5 {
            assert!(throttle.check(a, t0).is_ok());
            throttle.failed(a, t0);
        }
        let wait = throttle.check(a, t0).unwrap_err();
        assert!((wait.as_secs_f64() - 10.0).abs() < 1e-6, "{wait:?}");
        assert!(throttle.check(b, t0).is_ok());
        assert!(throttle.check(a, t0 + Duration::from_secs(5)).is_err());
        assert!(throttle.check(a, t0 + Duration::from_secs(10)).is_ok());
    }

    #[test]
    fn the_token_compares_whole() {
        let access = Access::new("secret-token".into(), vec!["localhost:1".into()]);
        assert!(access.grants_control(Some("secret-token")));
        for wrong in ["secret-toke", "secret-tokens", "", "SECRET-TOKEN"] {
            assert!(!access.grants_control(Some(wrong)), "{wrong}");
        }
        assert!(!access.grants_control(None));
        assert!(access.origin_allowed("https://localhost:1") && !access.origin_allowed("http://evil:1"));
    }
}
