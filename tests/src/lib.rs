//! Helpers shared by the end-to-end tests.

use burn::prelude::Tensor;
use sim::{Scenario, ScenarioSpec};

/// A scenario from TOML text, panicking with the error (tests only).
pub fn scenario(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "<test>", "test").unwrap_or_else(|e| panic!("{e}"))
}

/// A flat, empty world specification: grass only, no roads, objects or actors. Parsed, not
/// checked as a whole scenario: with no road loop there is nothing to drive, and the tests that
/// use it only cast rays at the world.
pub fn flat_empty_spec(size_m: f32, cell_m: f32) -> ScenarioSpec {
    let text = format!(
        "[world]\nsize_x_m = {size_m}\nsize_y_m = {size_m}\ncell_size_m = {cell_m}\n\
         [world.relief]\namplitude_m = 0.0\n[world.relief.micro]\nroad_m = 0.0\ngrass_m = 0.0\ndirt_m = 0.0\nrubble_m = 0.0\nvoid_m = 0.0\n\
         [world.coverage]\ndirt = 0.0\nrubble = 0.0\npuddle = 0.0\nvoid = 0.0\n\
         [world.roads]\nloops = 0\nbranches = 0\n\
         [world.vegetation]\ntree_density_per_ha = 0.0\nbush_density_per_ha = 0.0\n\
         [world.objects]\nrock_density_per_ha = 0.0\nlog_density_per_ha = 0.0\npoles = 0\nfences = 0\nbuildings = 0\n\
         [world.actors]\npeople = 0\nvehicles = 0\n"
    );
    toml::from_str(&text).unwrap_or_else(|e| panic!("{e}"))
}

/// A tensor's values as f32.
pub fn vec_of<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 data")
}

/// Asserts the largest absolute difference within `tol` of the largest magnitude of `b` (at
/// least 1).
pub fn assert_close(what: &str, a: Vec<f32>, b: Vec<f32>, tol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: sizes");
    let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= tol * scale, "{what}: max difference {worst} (scale {scale})");
}
