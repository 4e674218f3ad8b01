//! The engine's convolution pass alone (no burn), threads and batch varied.
use std::time::Instant;

use ufo::nn::engine::conv::{Epilogue, Packed, Pass, taps_stride1};
use ufo::nn::engine::plane::Plane;

fn main() {
    rows_norm();
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        for (b, c, hw) in [(1usize, 24usize, 256usize), (8, 24, 256), (1, 64, 128)] {
            let xg = Plane::new(b, c, hw, hw, 1);
            let x: Vec<f32> = (0..xg.len()).map(|i| ((i * 7919) % 13) as f32 * 0.1).collect();
            let (taps, order) = taps_stride1(3, 1, 1);
            let w: Vec<f32> = (0..c * c * 9).map(|i| ((i * 31) % 11) as f32 * 0.05).collect();
            let packed = Packed::forward(&w, c, c, [3, 3], &order);
            let og = Plane::new(b, c, hw, hw, 1);
            let mut out = vec![0.0f32; og.len()];
            let flops = 2.0 * (b * c * c * 9 * hw * hw) as f64;
            pool.install(|| {
                for stats in [false, true] {
                    let t = Instant::now();
                    let reps = 3;
                    for _ in 0..reps {
                        Pass {
                            src: &x,
                            src_plane: xg,
                            row_step: 1,
                            taps: &taps,
                            weights: &packed,
                        }
                        .run(&mut out, og, &Epilogue::default(), stats);
                    }
                    let s = t.elapsed().as_secs_f64() / reps as f64;
                    println!(
                        "{threads} threads b{b} c{c} {hw}^2 stats {stats}: {:.2} ms {:.0} GFLOP/s",
                        s * 1e3,
                        flops / s / 1e9
                    );
                }
                let pass = Pass {
                    src: &x,
                    src_plane: xg,
                    row_step: 1,
                    taps: &taps,
                    weights: &packed,
                };
                let t = Instant::now();
                let g = pass.weight_grad(&out, og);
                let s = t.elapsed().as_secs_f64();
                println!(
                    "   weight grad: {:.2} ms {:.0} GFLOP/s ({})",
                    s * 1e3,
                    flops / s / 1e9,
                    g.len()
                );
                let t = Instant::now();
                let st = ufo::nn::engine::norm::BatchStats::from_moments(
                    &ufo::nn::engine::norm::moments(&out, ufo::nn::engine::norm::Layout::Planes(og)),
                    1e-5,
                );
                let s0 = t.elapsed().as_secs_f64();
                let gamma = vec![1.0f32; c];
                let beta = vec![0.0f32; c];
                let t = Instant::now();
                let ng = ufo::nn::engine::norm::backward(
                    &out,
                    &x,
                    ufo::nn::engine::norm::Layout::Planes(og),
                    &st,
                    &gamma,
                    &beta,
                    true,
                );
                let s1 = t.elapsed().as_secs_f64();
                println!(
                    "   moments {:.2} ms, norm backward {:.2} ms ({})",
                    s0 * 1e3,
                    s1 * 1e3,
                    ng.dz.len()
                );
            });
        }
    }
}

#[allow(dead_code)]
fn rows_norm() {
    use ufo::nn::engine::norm::{BatchStats, Layout, backward, channel_sums, moments};
    let l = Layout::Rows { n: 58086, c: 32 };
    let z: Vec<f32> = (0..l.len()).map(|i| ((i * 7919) % 13) as f32 * 0.1 - 0.5).collect();
    let da: Vec<f32> = (0..l.len()).map(|i| ((i * 31) % 7) as f32 * 0.1 - 0.3).collect();
    let g = vec![1.0f32; 32];
    let b = vec![0.1f32; 32];
    for _ in 0..3 {
        let t = Instant::now();
        let st = BatchStats::from_moments(&moments(&z, l), 1e-5);
        let t1 = Instant::now();
        let r = backward(&z, &da, l, &st, &g, &b, true);
        let t2 = Instant::now();
        let s = channel_sums(&r.dz, l);
        let t3 = Instant::now();
        println!(
            "rows 58086x32: moments {:.2} ms, backward {:.2} ms, sums {:.2} ms ({})",
            (t1 - t).as_secs_f64() * 1e3,
            (t2 - t1).as_secs_f64() * 1e3,
            (t3 - t2).as_secs_f64() * 1e3,
            s.len()
        );
    }
}
