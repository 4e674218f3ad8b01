//! Seeded random streams. Each purpose (terrain, trees, actors...) gets its own stream derived
//! from the scenario seed, so adding an object kind does not move the terrain.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64's increment (the golden ratio in 64 bits).
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: a bijective, well-mixed finaliser of a 64-bit value.
pub fn finalise(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A cheap, well-mixed 64-bit hash of `seed` and `salt`: SplitMix64's first output from the
/// state `seed ^ salt * GAMMA`. The world, the sensors and the drive draw from it.
pub fn mix(seed: u64, salt: u64) -> u64 {
    finalise((seed ^ salt.wrapping_mul(GAMMA)).wrapping_add(GAMMA))
}

/// The same hash without SplitMix64's increment: `finalise(seed ^ salt * GAMMA)`. The training
/// stream and the noisy oracle were seeded with it from the start; kept so that their figures
/// stay reproducible.
pub fn mix_unincremented(seed: u64, salt: u64) -> u64 {
    finalise(seed ^ salt.wrapping_mul(GAMMA))
}

/// A uniform in [0, 1) from the top 24 bits of a 64-bit hash (an f32's mantissa: every value
/// exact, the same on every machine).
#[inline]
pub fn unit_f32(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_two_hashes_differ_by_the_increment_only() {
        assert_eq!(mix(3, 4), finalise((3 ^ 4u64.wrapping_mul(GAMMA)).wrapping_add(GAMMA)));
        assert_eq!(mix_unincremented(3, 4), finalise(3 ^ 4u64.wrapping_mul(GAMMA)));
        // Published SplitMix64 value: the first output of seed 0 is 0xE220A8397B1DCDAF.
        assert_eq!(mix(0, 0), 0xE220_A839_7B1D_CDAF);
    }
}

/// Named streams of the world generator.
#[derive(Clone, Copy, Debug)]
#[repr(u64)]
pub enum Stream {
    Relief = 1,
    Roads = 2,
    Materials = 3,
    Micro = 4,
    Trees = 5,
    Bushes = 6,
    Statics = 7,
    Actors = 8,
    Sensors = 9,
    Drive = 10,
    Potholes = 11,
}

/// The generator of one stream.
pub fn stream(seed: u64, which: Stream) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix(seed, which as u64))
}

/// A seed for noise fields of one stream, `k` telling fields apart.
pub fn field_seed(seed: u64, which: Stream, k: u64) -> u64 {
    mix(mix(seed, which as u64), 0x1000 + k)
}
