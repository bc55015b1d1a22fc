//! The trainer's random numbers (view order, sampled pixels, where split Gaussians go):
//! SplitMix64, whose whole state is one `u64`, so that a checkpoint carries it and a resumed run
//! draws what the run would have drawn had it not stopped.

/// SplitMix64 (Steele, Lea and Flood 2014): one 64-bit add and a mix per draw.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TrainRng {
    state: u64,
}

impl TrainRng {
    pub fn seed_from_u64(seed: u64) -> TrainRng {
        TrainRng { state: seed }
    }

    /// The whole state: `TrainRng::from_state(r.state())` draws what `r` draws.
    pub fn state(&self) -> u64 {
        self.state
    }

    pub fn from_state(state: u64) -> TrainRng {
        TrainRng { state }
    }
}

impl rand::RngCore for TrainRng {
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    fn fill_bytes(&mut self, dst: &mut [u8]) {
        for chunk in dst.chunks_mut(8) {
            let bytes = self.next_u64().to_le_bytes();
            chunk.copy_from_slice(&bytes[..chunk.len()]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, RngCore};

    #[test]
    fn the_state_alone_continues_the_sequence_and_draws_look_uniform() {
        // The reference outputs of SplitMix64 seeded with 0 (as in Vigna's C code).
        let mut r = TrainRng::seed_from_u64(0);
        assert_eq!([r.next_u64(), r.next_u64()], [0xe220_a839_7b1d_cdaf, 0x6e78_9e6a_a1b9_65f4]);
        let mut a = TrainRng::seed_from_u64(42);
        for _ in 0..17 {
            a.next_u64();
        }
        let mut b = TrainRng::from_state(a.state());
        assert!((0..100).all(|_| a.next_u64() == b.next_u64()));
        let mean = (0..100_000).map(|_| a.random::<f64>()).sum::<f64>() / 100_000.0;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        let mut bytes = [0u8; 13];
        a.fill_bytes(&mut bytes);
        assert!(bytes.iter().any(|&x| x != 0));
    }
}
