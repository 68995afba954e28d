//! Credentials: an operator token (control plane), a trainer token (training
//! plane), a viewer token (watching only) and one token per robot seat, each of 128 random bits from the
//! operating system, written as 32 hex digits.

use super::EpisodeId;
use crate::world::RobotId;

/// Random bits per token.
pub const TOKEN_BITS: usize = 128;

/// A fresh random token (32 hex digits).
pub fn new_token() -> String {
    let mut bytes = [0u8; TOKEN_BITS / 8];
    // The OS generator only fails on a broken system; fall back to time and
    // address entropy mixed through a hash rather than panicking.
    if getrandom::fill(&mut bytes).is_err() {
        use std::hash::{BuildHasher, Hasher};
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0),
        );
        let a = h.finish();
        h.write_u64(a);
        bytes[..8].copy_from_slice(&a.to_le_bytes());
        bytes[8..].copy_from_slice(&h.finish().to_le_bytes());
    }
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Compares two tokens in time independent of where they differ.
pub fn tokens_equal(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Which seat a seat token opens.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SeatIdentity {
    /// The episode.
    pub episode: EpisodeId,
    /// The robot.
    pub robot: RobotId,
}

/// Who a request's credential says it is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Principal {
    /// The operator: the control plane.
    Operator,
    /// The trainer: the training plane.
    Trainer,
    /// A viewer: watches episodes and batches, changes nothing.
    Viewer,
    /// One robot's seat.
    Seat(SeatIdentity),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_128_bit_hex_and_distinct() {
        let a = new_token();
        let b = new_token();
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
        assert!(tokens_equal(&a, &a.clone()));
        assert!(!tokens_equal(&a, &b));
    }
}
