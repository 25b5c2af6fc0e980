//! Deterministic nuScenes tokens: 32 lowercase hex characters, as the real tables use, drawn
//! from a seeded ChaCha stream so that the same seed always yields the same dataset.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A stream of unique-looking tokens.
#[derive(Debug, Clone)]
pub struct TokenGen {
    rng: ChaCha8Rng,
}

impl TokenGen {
    /// A token stream for `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7031_0ce5_u64),
        }
    }

    /// The next token.
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> String {
        format!("{:032x}", self.rng.random::<u128>())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_32_hex_deterministic_and_distinct() {
        let a: Vec<String> = {
            let mut g = TokenGen::new(3);
            (0..100).map(|_| g.next()).collect()
        };
        let mut g = TokenGen::new(3);
        assert_eq!(a[0], g.next());
        assert!(
            a.iter()
                .all(|t| t.len() == 32 && t.bytes().all(|b| b.is_ascii_hexdigit()))
        );
        let unique: std::collections::HashSet<_> = a.iter().collect();
        assert_eq!(unique.len(), 100);
        assert_ne!(a[0], TokenGen::new(4).next());
    }
}
