//! The road network: closed loops around the world's centre and branches out to its edge,
//! with height profiles that follow the relief under a grade limit.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::grid::GridSpec;
use crate::scenario::spec::{RoadKind, RoadSpec};

/// Spacing of centreline samples, metres.
pub const ROAD_SAMPLE_M: f32 = 0.5;

/// One road: a centreline with a height per sample.
#[derive(Clone, Debug, PartialEq)]
pub struct Road {
    /// Road or trail.
    pub kind: RoadKind,
    /// Centreline samples, world metres, `ROAD_SAMPLE_M` apart.
    pub centreline: Vec<[f32; 2]>,
    /// Road surface height at each centreline sample, metres.
    pub profile_m: Vec<f32>,
    /// True for a closed loop (the last sample joins the first).
    pub closed: bool,
    /// Width of the driven surface, metres.
    pub width_m: f32,
}

impl Road {
    /// Length of the centreline, metres.
    pub fn length_m(&self) -> f32 {
        let n = self.centreline.len();
        let segments = if self.closed { n } else { n.saturating_sub(1) };
        (0..segments)
            .map(|i| dist(self.centreline[i], self.centreline[(i + 1) % n]))
            .sum()
    }

    /// Segments as index pairs.
    pub fn segments(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let n = self.centreline.len();
        let count = if self.closed { n } else { n.saturating_sub(1) };
        (0..count).map(move |i| (i, (i + 1) % n))
    }
}

pub(crate) fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Centrelines of the network (heights not yet set).
pub fn layout(spec: &RoadSpec, grid: &GridSpec, rng: &mut ChaCha8Rng) -> Vec<Road> {
    let (lo, hi) = grid.bounds();
    let size = (hi[0] - lo[0]).min(hi[1] - lo[1]);
    let margin = spec.width_m + 2.0;
    let clamp = |p: [f32; 2]| {
        [
            p[0].clamp(lo[0] + margin, hi[0] - margin),
            p[1].clamp(lo[1] + margin, hi[1] - margin),
        ]
    };
    let mut roads = Vec::new();
    for k in 0..spec.loops {
        // Loops after the first shrink and shift so that they cross the first one.
        let radius = spec.loop_radius_frac * size * (1.0 - 0.18 * k as f32);
        let centre = if k == 0 {
            [0.0, 0.0]
        } else {
            let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            [0.3 * radius * a.cos(), 0.3 * radius * a.sin()]
        };
        // Radius wiggle: a few low harmonics with random phases, amplitudes falling as 1/h.
        let harmonics: Vec<(f32, f32, f32)> = (2..6)
            .map(|h| {
                (
                    h as f32,
                    rng.random_range(0.0..std::f32::consts::TAU),
                    rng.random_range(0.3..1.0) / h as f32,
                )
            })
            .collect();
        let norm: f32 = harmonics.iter().map(|h| h.2).sum();
        let r_of = |a: f32| {
            let w: f32 = harmonics
                .iter()
                .map(|(h, ph, amp)| amp * (h * a + ph).sin())
                .sum::<f32>()
                / norm;
            radius * (1.0 + spec.wiggle * w)
        };
        // Dense polar samples, then resampled to even arc length.
        let dense: Vec<[f32; 2]> = (0..4096)
            .map(|i| {
                let a = i as f32 / 4096.0 * std::f32::consts::TAU;
                let r = r_of(a);
                clamp([centre[0] + r * a.cos(), centre[1] + r * a.sin()])
            })
            .collect();
        roads.push(Road {
            kind: spec.kind,
            centreline: resample(&dense, true),
            profile_m: Vec::new(),
            closed: true,
            width_m: spec.width_m,
        });
    }
    let Some(first) = roads.first().cloned() else {
        return roads;
    };
    for _ in 0..spec.branches {
        // Leave the first loop outwards, curving gently, until the world's edge.
        let start = rng.random_range(0..first.centreline.len());
        let p0 = first.centreline[start];
        let mut heading = p0[1].atan2(p0[0]) + rng.random_range(-0.4..0.4);
        let curvature: f32 = rng.random_range(-0.004..0.004);
        let mut p = p0;
        let mut dense = vec![p];
        for _ in 0..20_000 {
            heading += curvature;
            p = [p[0] + 0.25 * heading.cos(), p[1] + 0.25 * heading.sin()];
            if clamp(p) != p {
                break;
            }
            dense.push(p);
        }
        if dense.len() > 8 {
            roads.push(Road {
                kind: spec.kind,
                centreline: resample(&dense, false),
                profile_m: Vec::new(),
                closed: false,
                width_m: spec.width_m,
            });
        }
    }
    roads
}

/// Resamples a polyline to `ROAD_SAMPLE_M` spacing (closed loops to an even division).
fn resample(points: &[[f32; 2]], closed: bool) -> Vec<[f32; 2]> {
    let n = points.len();
    let segs: Vec<(usize, usize)> = if closed {
        (0..n).map(|i| (i, (i + 1) % n)).collect()
    } else {
        (0..n - 1).map(|i| (i, i + 1)).collect()
    };
    let total: f32 = segs.iter().map(|&(a, b)| dist(points[a], points[b])).sum();
    let count = ((total / ROAD_SAMPLE_M).round() as usize).max(2);
    let step = total / count as f32;
    let mut out = Vec::with_capacity(count + 1);
    let mut seg = 0;
    let mut seg_start = 0.0f32;
    let samples = if closed { count } else { count + 1 };
    for k in 0..samples {
        let s = (k as f32 * step).min(total);
        while seg + 1 < segs.len() && seg_start + dist(points[segs[seg].0], points[segs[seg].1]) < s {
            seg_start += dist(points[segs[seg].0], points[segs[seg].1]);
            seg += 1;
        }
        let (a, b) = (points[segs[seg].0], points[segs[seg].1]);
        let len = dist(a, b).max(1e-9);
        let t = ((s - seg_start) / len).clamp(0.0, 1.0);
        out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
    }
    out
}

/// Sets each road's profile: the terrain under it, smoothed over `smooth_m`, then limited to
/// `max_grade`. Branches start at the height of the loop they leave.
pub fn set_profiles(roads: &mut [Road], max_grade: f32, sample_height: impl Fn(f32, f32) -> f32) {
    let smooth_m = 30.0;
    let half_window = (smooth_m / ROAD_SAMPLE_M / 2.0) as isize;
    let dh = max_grade * ROAD_SAMPLE_M;
    let mut loop_points: Vec<([f32; 2], f32)> = Vec::new();
    for road in roads.iter_mut() {
        let n = road.centreline.len() as isize;
        let raw: Vec<f32> = road.centreline.iter().map(|p| sample_height(p[0], p[1])).collect();
        // Moving average (wrapping for loops, shrinking windows at open ends).
        let mut prof: Vec<f32> = (0..n)
            .map(|i| {
                let (mut sum, mut count) = (0.0f64, 0usize);
                for k in -half_window..=half_window {
                    let j = i + k;
                    let j = if road.closed {
                        j.rem_euclid(n)
                    } else if j < 0 || j >= n {
                        continue;
                    } else {
                        j
                    };
                    sum += raw[j as usize] as f64;
                    count += 1;
                }
                (sum / count as f64) as f32
            })
            .collect();
        if road.closed {
            // Min passes both ways until stable: |slope| <= max_grade everywhere, seam included.
            for _ in 0..64 {
                let mut changed = false;
                for i in 0..2 * n as usize {
                    let (a, b) = (i % n as usize, (i + 1) % n as usize);
                    if prof[b] > prof[a] + dh {
                        prof[b] = prof[a] + dh;
                        changed = true;
                    }
                }
                for i in (0..2 * n as usize).rev() {
                    let (a, b) = ((i + 1) % n as usize, i % n as usize);
                    if prof[b] > prof[a] + dh {
                        prof[b] = prof[a] + dh;
                        changed = true;
                    }
                }
                if !changed {
                    break;
                }
            }
            loop_points.extend(road.centreline.iter().copied().zip(prof.iter().copied()));
        } else {
            // Pin the start to the loop it leaves, then clamp forward.
            if let Some(&(_, h)) = loop_points
                .iter()
                .min_by(|a, b| dist(a.0, road.centreline[0]).total_cmp(&dist(b.0, road.centreline[0])))
            {
                prof[0] = h;
            }
            for i in 1..n as usize {
                prof[i] = prof[i].clamp(prof[i - 1] - dh, prof[i - 1] + dh);
            }
        }
        road.profile_m = prof;
    }
}

/// Per-sample distance to the nearest road centreline and that road's height there.
#[derive(Clone, Debug)]
pub struct RoadField {
    /// Distance to the nearest centreline, metres (`f32::INFINITY` farther than `reach_m`).
    pub distance_m: Vec<f32>,
    /// Road surface height at the nearest centreline point, metres.
    pub height_m: Vec<f32>,
    /// How far from a centreline distances were computed, metres.
    pub reach_m: f32,
}

impl RoadField {
    /// Computes the field within `reach_m` of every centreline. Rows are filled in parallel;
    /// within a row, segments are visited in network order, so the result does not depend on
    /// the thread count.
    pub fn compute(roads: &[Road], grid: &GridSpec, reach_m: f32) -> RoadField {
        let mut distance_m = vec![f32::INFINITY; grid.len()];
        let mut height_m = vec![0.0f32; grid.len()];
        struct Seg {
            pa: [f32; 2],
            pb: [f32; 2],
            ha: f32,
            hb: f32,
            xs: std::ops::Range<usize>,
        }
        let mut segs = Vec::new();
        let mut rows: Vec<Vec<u32>> = vec![Vec::new(); grid.ny];
        // Chords of FIELD_CHORD samples (2 m): on the tightest loop curvature the chord
        // deviates from the arc by under 2 cm, and each sample sees a quarter of the segments.
        const FIELD_CHORD: usize = 4;
        for road in roads {
            let n = road.centreline.len();
            let mut chords: Vec<(usize, usize)> = (0..n.saturating_sub(1))
                .step_by(FIELD_CHORD)
                .map(|a| (a, (a + FIELD_CHORD).min(n - 1)))
                .collect();
            if road.closed {
                let end = chords.last().map_or(0, |c| c.1);
                chords.push((end, 0));
            }
            for (a, b) in chords {
                let (pa, pb) = (road.centreline[a], road.centreline[b]);
                let min = [pa[0].min(pb[0]) - reach_m, pa[1].min(pb[1]) - reach_m];
                let max = [pa[0].max(pb[0]) + reach_m, pa[1].max(pb[1]) + reach_m];
                let Some((xs, ys)) = grid.sample_range(min, max) else {
                    continue;
                };
                for iy in ys {
                    rows[iy].push(segs.len() as u32);
                }
                segs.push(Seg {
                    pa,
                    pb,
                    ha: road.profile_m[a],
                    hb: road.profile_m[b],
                    xs,
                });
            }
        }
        distance_m
            .par_chunks_mut(grid.nx)
            .zip(height_m.par_chunks_mut(grid.nx))
            .zip(rows.par_iter())
            .enumerate()
            .for_each(|(iy, ((dist_row, height_row), list))| {
                for &k in list {
                    let s = &segs[k as usize];
                    let d = [s.pb[0] - s.pa[0], s.pb[1] - s.pa[1]];
                    let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-12);
                    for ix in s.xs.clone() {
                        let p = grid.position(ix, iy);
                        let t = (((p[0] - s.pa[0]) * d[0] + (p[1] - s.pa[1]) * d[1]) / len2).clamp(0.0, 1.0);
                        let q = [s.pa[0] + t * d[0], s.pa[1] + t * d[1]];
                        let dd = dist(p, q);
                        if dd < dist_row[ix] && dd <= reach_m {
                            dist_row[ix] = dd;
                            height_row[ix] = s.ha + t * (s.hb - s.ha);
                        }
                    }
                }
            });
        RoadField {
            distance_m,
            height_m,
            reach_m,
        }
    }
}
