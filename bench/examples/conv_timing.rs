//! Micro-timings of the engine's conv op at the lean U-Net's first level.
use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use ufo::nn::engine::layers::{ConvBnRelu, pad_tensor};

fn main() {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    for (b, c, hw) in [(1usize, 24usize, 256usize), (8, 24, 256), (1, 96, 32)] {
        let flops = 2.0 * (b * c * c * 9 * hw * hw) as f64;
        let device = Device::flex();
        let layer = ConvBnRelu::new(c, c, 3, 1, 1, &device);
        let x = pad_tensor(Tensor::<4>::random(
            [b, c, hw, hw],
            Distribution::Normal(0.0, 1.0),
            &device,
        ));
        let _ = x.clone().into_data();
        for _ in 0..3 {
            let t = Instant::now();
            let y = layer.forward_padded(x.clone());
            let _ = y.dims();
            let s = t.elapsed().as_secs_f64();
            println!(
                "inference b{b} c{c} {hw}^2: {:.2} ms, {:.0} GFLOP/s",
                s * 1e3,
                flops / s / 1e9
            );
        }
        let device = Device::flex().autodiff();
        let layer = ConvBnRelu::new(c, c, 3, 1, 1, &device);
        let x = pad_tensor(Tensor::<4>::random(
            [b, c, hw, hw],
            Distribution::Normal(0.0, 1.0),
            &device,
        ))
        .require_grad();
        for _ in 0..3 {
            let t = Instant::now();
            let y = layer.forward_padded(x.clone());
            let t1 = Instant::now();
            let g = y.sum().backward();
            let _ = x.grad(&g);
            let t2 = Instant::now();
            println!(
                "train b{b} c{c} {hw}^2: forward {:.1} ms ({:.0} GFLOP/s), backward {:.1} ms ({:.0} GFLOP/s for 2x)",
                (t1 - t).as_secs_f64() * 1e3,
                flops / (t1 - t).as_secs_f64() / 1e9,
                (t2 - t1).as_secs_f64() * 1e3,
                2.0 * flops / (t2 - t1).as_secs_f64() / 1e9
            );
        }
    }
}
