//! Deterministic random streams.
//!
//! Rule: one independent stream per (scenario seed, component name, instance number). The
//! stream's 256-bit ChaCha key is `SHA-256("navbox-rng-v1" || seed_le || component || 0x00 ||
//! instance_le)`. Adding a component or an instance (a satellite channel, say) never changes
//! the numbers drawn by the others.

use rand_chacha::ChaCha12Rng;
use rand_chacha::rand_core::SeedableRng;
use sha2::{Digest, Sha256};

/// The random generator used everywhere in navbox.
pub type NavRng = ChaCha12Rng;

/// The stream for `(seed, component, instance)`. `component` names the consumer, e.g.
/// `"imu.gyro.noise"` or `"gnss.pvt-noise"`.
pub fn stream(seed: u64, component: &str, instance: u32) -> NavRng {
    let mut h = Sha256::new();
    h.update(b"navbox-rng-v1");
    h.update(seed.to_le_bytes());
    h.update(component.as_bytes());
    h.update([0u8]);
    h.update(instance.to_le_bytes());
    let key: [u8; 32] = h.finalize().into();
    NavRng::from_seed(key)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_independent() {
        let a: Vec<u64> = stream(7, "imu.gyro", 0).random_iter().take(4).collect();
        let b: Vec<u64> = stream(7, "imu.gyro", 0).random_iter().take(4).collect();
        let c: Vec<u64> = stream(7, "imu.gyro", 1).random_iter().take(4).collect();
        let d: Vec<u64> = stream(8, "imu.gyro", 0).random_iter().take(4).collect();
        let e: Vec<u64> = stream(7, "imu.accel", 0).random_iter().take(4).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        assert_ne!(a, e);
    }
}
