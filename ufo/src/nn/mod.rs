//! The networks and the engine they run on: the sparse 3D engine ([`sparse`]), the UFO fusion
//! network ([`fusion`]) and the image segmentation network ([`seg2d`]).

pub mod engine;
pub mod fusion;
pub mod seg2d;
pub mod sparse;
pub mod sparse_kernel;

use std::sync::Mutex;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

/// Builds a network with the device's generator seeded by `seed` and draws every one of its
/// parameters before returning, all under one process-wide lock. Burn's flex backend keeps one
/// random generator for the whole process, and burn's layers draw their weights lazily (at
/// their first use): two networks built or first run at once on two threads (the trainings of a
/// run side by side, the cells of a sweep) would draw from each other's stream, and the same
/// seed would give other weights.
pub fn seeded<M: Module>(device: &Device, seed: u64, build: impl FnOnce() -> M) -> M {
    struct Draw;
    impl ModuleVisitor for Draw {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            // Reading a lazy parameter initialises it.
            drop(param.val());
        }
    }
    with_seeded_rng(device, seed, || {
        let model = build();
        model.visit(&mut Draw);
        model
    })
}

/// Runs `f` with the device's generator seeded by `seed`, under the lock of [`seeded`]: for
/// anything else that draws from burn's generator (`Tensor::random`, a network built to load
/// weights into), which would otherwise take numbers from the stream of a network being built
/// on another thread.
pub fn with_seeded_rng<T>(device: &Device, seed: u64, f: impl FnOnce() -> T) -> T {
    static DEVICE_RNG: Mutex<()> = Mutex::new(());
    let _lock = DEVICE_RNG.lock().unwrap_or_else(|e| e.into_inner());
    device.seed(seed);
    f()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::fusion::{FusionNet, NetConfig, Variant};
    use sim::scenario::PipelinePreset;

    fn weights(model: &FusionNet) -> Vec<f32> {
        struct All(Vec<f32>);
        impl ModuleVisitor for All {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.0
                    .extend(param.val().into_data().try_to_vec::<f32>().expect("f32 weights"));
            }
        }
        let mut all = All(Vec::new());
        model.visit(&mut all);
        all.0
    }

    #[test]
    fn a_seed_gives_the_same_weights_while_other_threads_seed_the_device() {
        let cfg = NetConfig::preset(PipelinePreset::Ci, 8, Variant::Ufo);
        let device = Device::flex();
        let build = |seed| seeded(&device, seed, || FusionNet::new(&cfg, &device));
        let alone = weights(&build(11));
        let together: Vec<Vec<f32>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4u64)
                .map(|k| s.spawn(move || weights(&build(if k % 2 == 0 { 11 } else { 12 }))))
                .collect();
            handles.into_iter().map(|h| h.join().expect("thread")).collect()
        });
        assert_eq!(together[0], alone);
        assert_eq!(together[2], alone);
        assert_ne!(together[1], alone, "another seed, other weights");
    }
}
