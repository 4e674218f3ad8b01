//! Ground materials: puddles, the road and its dirt shoulders, then rubble, dirt and void
//! patches chosen by noise quantiles so that each covers the scenario's fraction.

use rayon::prelude::*;

use crate::class::Class;
use crate::grid::GridSpec;
use crate::rng::{Stream, field_seed};
use crate::scenario::spec::{RoadKind, WorldSpec};
use crate::world::noise_field::{Fbm, threshold_for_top};
use crate::world::road::RoadField;

/// Lays out the ground material of every sample.
pub fn layout(spec: &WorldSpec, grid: &GridSpec, puddle_mask: &[bool], roads: &RoadField) -> Vec<Class> {
    let seed = spec.seed;
    let hw = spec.roads.width_m * 0.5;
    let road_class = match spec.roads.kind {
        RoadKind::Road => Class::Road,
        RoadKind::Trail => Class::Dirt,
    };
    // The shoulder's width wanders between 40% and 160% of the nominal.
    let wander = Fbm::new(field_seed(seed, Stream::Materials, 0), 12.0, 2, 0.5);
    let mut ground: Vec<Class> = (0..grid.len())
        .into_par_iter()
        .map(|i| {
            if puddle_mask[i] {
                return Class::Puddle;
            }
            let d = roads.distance_m[i];
            if d <= hw {
                return road_class;
            }
            if spec.roads.shoulder_m > 0.0 && d.is_finite() {
                let [x, y] = grid.position(i % grid.nx, i / grid.nx);
                let shoulder =
                    spec.roads.shoulder_m * (1.0 + 0.6 * wander.get(x, y).clamp(-1.0, 1.0) / 0.5).clamp(0.4, 1.6);
                if d <= hw + shoulder {
                    return Class::Dirt;
                }
            }
            Class::Grass
        })
        .collect();
    let n = grid.len() as f64;
    let count_of = |g: &[Class], c: Class| g.par_iter().filter(|&&v| v == c).count();
    // Patches, each on what is still grass. Dirt prefers the surroundings of the road.
    let patches: [(Class, f32, f32, f32); 3] = [
        (Class::Rubble, spec.coverage.rubble, 28.0, 0.0),
        (Class::Dirt, spec.coverage.dirt, 16.0, 0.012),
        (Class::Void, spec.coverage.void, 5.0, 0.0),
    ];
    for (k, (class, fraction, wavelength, road_bias)) in patches.into_iter().enumerate() {
        let have = count_of(&ground, class);
        let want = ((fraction as f64 * n).round() as usize).saturating_sub(have);
        if want == 0 {
            continue;
        }
        let field = Fbm::new(field_seed(seed, Stream::Materials, 1 + k as u64), wavelength, 4, 0.5)
            .sample_grid_smooth(grid, 5.0);
        let score: Vec<f32> = (0..grid.len())
            .into_par_iter()
            .map(|i| {
                if ground[i] != Class::Grass {
                    return f32::NEG_INFINITY;
                }
                let d = roads.distance_m[i];
                let bias = if d.is_finite() {
                    road_bias * (roads.reach_m - d).max(0.0)
                } else {
                    0.0
                };
                field[i] + bias
            })
            .collect();
        if let Some(t) = threshold_for_top(&score, want) {
            ground.par_iter_mut().zip(score.par_iter()).for_each(|(g, &s)| {
                if s > t && s.is_finite() {
                    *g = class;
                }
            });
        }
    }
    ground
}
