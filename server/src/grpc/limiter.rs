//! Rate limiting of bad credentials per client address: after
//! `max_failures` bad or missing tokens within `window`, every request from
//! that address is refused with RESOURCE_EXHAUSTED, unchecked, for
//! `lockout`. Streams already open are not touched. (Guessing a 128-bit
//! token is hopeless anyway; the limit keeps a misbehaving client from
//! costing the server work and filling its log.)

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Failure counts per address.
pub struct FailureLimiter {
    max_failures: u32,
    window: Duration,
    lockout: Duration,
    seen: Mutex<HashMap<IpAddr, Record>>,
}

#[derive(Clone, Copy)]
struct Record {
    window_start: Instant,
    failures: u32,
    locked_until: Option<Instant>,
}

/// Most addresses tracked; beyond it the oldest windows are forgotten.
const MAX_TRACKED: usize = 4096;

impl FailureLimiter {
    /// `max_failures` bad credentials per `window` locks an address out for `lockout`.
    pub fn new(max_failures: u32, window: Duration, lockout: Duration) -> Self {
        Self {
            max_failures: max_failures.max(1),
            window,
            lockout,
            seen: Mutex::new(HashMap::new()),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<IpAddr, Record>> {
        self.seen.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The time left on `addr`'s lockout, if it is locked out now.
    pub fn locked(&self, addr: IpAddr) -> Option<Duration> {
        let now = Instant::now();
        self.lock()
            .get(&addr)
            .and_then(|r| r.locked_until)
            .and_then(|t| t.checked_duration_since(now))
    }

    /// Counts one bad credential from `addr`.
    pub fn fail(&self, addr: IpAddr) {
        let now = Instant::now();
        let mut seen = self.lock();
        if seen.len() >= MAX_TRACKED && !seen.contains_key(&addr) {
            let window = self.window;
            seen.retain(|_, r| now.duration_since(r.window_start) < window || r.locked_until.is_some_and(|t| t > now));
        }
        let r = seen.entry(addr).or_insert(Record {
            window_start: now,
            failures: 0,
            locked_until: None,
        });
        if now.duration_since(r.window_start) >= self.window {
            *r = Record {
                window_start: now,
                failures: 0,
                locked_until: r.locked_until.filter(|&t| t > now),
            };
        }
        r.failures += 1;
        if r.failures >= self.max_failures {
            r.locked_until = Some(now + self.lockout);
            r.failures = 0;
            r.window_start = now;
        }
    }
}

impl Default for FailureLimiter {
    /// 20 bad credentials in 10 s lock an address out for 10 s.
    fn default() -> Self {
        Self::new(20, Duration::from_secs(10), Duration::from_secs(10))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nth_failure_locks_the_address_out_and_only_it() {
        let l = FailureLimiter::new(3, Duration::from_secs(60), Duration::from_millis(200));
        let (a, b): (IpAddr, IpAddr) = ("10.0.0.1".parse().unwrap(), "10.0.0.2".parse().unwrap());
        l.fail(a);
        l.fail(a);
        assert!(l.locked(a).is_none());
        l.fail(a);
        let left = l.locked(a).expect("locked");
        assert!(left <= Duration::from_millis(200) && left > Duration::from_millis(100));
        assert!(l.locked(b).is_none(), "another address is not locked");
        std::thread::sleep(Duration::from_millis(250));
        assert!(l.locked(a).is_none(), "the lockout ends");
    }
}
