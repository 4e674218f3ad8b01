//! Image segmenters that need no training: the exact label image, and a "noisy oracle" that
//! corrupts it with a confusion model (class confusions in blobs, boundary errors, scattered
//! flips) so that sweeps can set segmentation quality directly.

use sim::rng::{mix_unincremented as hash, unit_f32};
use sim::{Class, UNKNOWN_LABEL};

/// How an image is segmented.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Segmenter {
    /// The exact label image.
    Exact,
    /// The exact label image corrupted at `noise` in [0, 1] (0: exact).
    NoisyOracle { noise: f32, seed: u64 },
}

/// The class a segmenter confuses `class` with (the confusable pairs of off-road imagery).
pub fn confusable(class: u8) -> u8 {
    let c = match Class::from_index(class) {
        Some(Class::Dirt) => Class::Grass,
        Some(Class::Grass) => Class::Bush,
        Some(Class::Bush) => Class::Tree,
        Some(Class::Tree) => Class::Bush,
        Some(Class::Rubble) => Class::Dirt,
        Some(Class::Puddle) => Class::Dirt,
        Some(Class::Road) => Class::Dirt,
        Some(Class::Static) => Class::Void,
        Some(Class::Dynamic) => Class::Static,
        Some(Class::Void) => Class::Static,
        None => return class,
    };
    c.index()
}

impl Segmenter {
    /// Segments frame `index`: returns a class index per pixel.
    pub fn segment(&self, label: &[u8], width: u32, height: u32, index: u64) -> Vec<u8> {
        match *self {
            Segmenter::Exact => label.to_vec(),
            Segmenter::NoisyOracle { noise, seed } => {
                noisy(label, width as usize, height as usize, noise, hash(seed, index))
            }
        }
    }
}

fn noisy(label: &[u8], w: usize, h: usize, noise: f32, seed: u64) -> Vec<u8> {
    let mut out = label.to_vec();
    if noise <= 0.0 {
        return out;
    }
    // Blobs: discs where the class turns into its confusable partner.
    let blobs = (noise * 40.0).round() as u64;
    for b in 0..blobs {
        let (cx, cy) = (
            unit_f32(hash(seed, 3 * b)) * w as f32,
            unit_f32(hash(seed, 3 * b + 1)) * h as f32,
        );
        let r = 3.0 + unit_f32(hash(seed, 3 * b + 2)) * 0.08 * w as f32;
        let (x0, x1) = ((cx - r).max(0.0) as usize, ((cx + r) as usize).min(w - 1));
        let (y0, y1) = ((cy - r).max(0.0) as usize, ((cy + r) as usize).min(h - 1));
        for y in y0..=y1 {
            for x in x0..=x1 {
                if (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) <= r * r {
                    out[y * w + x] = confusable(label[y * w + x]);
                }
            }
        }
    }
    // Boundary errors and scattered flips.
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let hv = hash(seed ^ 0xB0B, i as u64);
            let here = label[i];
            if here == UNKNOWN_LABEL {
                continue;
            }
            let neighbour = [(1isize, 0isize), (-1, 0), (0, 1), (0, -1), (2, 0), (0, 2)]
                .iter()
                .find_map(|&(dx, dy)| {
                    let (nx, ny) = (x as isize + dx, y as isize + dy);
                    (nx >= 0
                        && ny >= 0
                        && (nx as usize) < w
                        && (ny as usize) < h
                        && label[ny as usize * w + nx as usize] != here)
                        .then(|| label[ny as usize * w + nx as usize])
                });
            if let Some(n) = neighbour
                && unit_f32(hv) < 0.8 * noise
            {
                out[i] = n;
                continue;
            }
            if unit_f32(hash(hv, 7)) < 0.05 * noise {
                out[i] = confusable(here);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_zero_is_exact_and_noise_corrupts_more_as_it_rises() {
        let (w, h) = (64usize, 40usize);
        let label: Vec<u8> = (0..w * h)
            .map(|i| {
                if (i % w) < 30 {
                    Class::Grass.index()
                } else {
                    Class::Dirt.index()
                }
            })
            .collect();
        assert_eq!(
            Segmenter::NoisyOracle { noise: 0.0, seed: 1 }.segment(&label, w as u32, h as u32, 0),
            label
        );
        let wrong = |noise| {
            Segmenter::NoisyOracle { noise, seed: 1 }
                .segment(&label, w as u32, h as u32, 0)
                .iter()
                .zip(&label)
                .filter(|(a, b)| a != b)
                .count()
        };
        assert!(
            wrong(0.1) < wrong(0.4) && wrong(0.4) < wrong(0.9),
            "{} {} {}",
            wrong(0.1),
            wrong(0.4),
            wrong(0.9)
        );
    }
}
