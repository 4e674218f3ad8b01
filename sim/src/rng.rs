//! Seeded random streams. Each purpose (terrain, trees, actors...) gets its own stream derived
//! from the scenario seed, so adding an object kind does not move the terrain.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finaliser of `seed` and `salt`: a cheap, well-mixed 64-bit hash.
pub fn mix(seed: u64, salt: u64) -> u64 {
    let mut z = seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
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
}

/// The generator of one stream.
pub fn stream(seed: u64, which: Stream) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix(seed, which as u64))
}

/// A seed for noise fields of one stream, `k` telling fields apart.
pub fn field_seed(seed: u64, which: Stream, k: u64) -> u64 {
    mix(mix(seed, which as u64), 0x1000 + k)
}
