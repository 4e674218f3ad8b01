//! The image segmentation network learns (its loss falls) and beats a per-pixel colour
//! classifier (the most frequent class per 16^3 colour bin, fitted on the same images) in
//! pixel accuracy on held-out frames of another trajectory. At this scale (80 training images
//! of the CI camera's 160 x 100, 250 steps) it scored 0.484 mIoU against the classifier's 0.271
//! (accuracy 0.910 against 0.797; puddles and rubble at 0); on the default scenario see
//! `ufo-bench pseudo-label --segmenter network`. Both are printed.

use sim::drive::routes;
use sim::simulate::Simulator;
use sim::{Scenario, World};
use ufo::ConfusionMatrix;
use ufo::nn::seg2d::{ColourClassifier, SegSample, SegTrainConfig, resize_label, resize_rgb, segment, train};
use ufo::train::Schedule;

#[test]
fn the_network_learns_and_is_scored_against_a_colour_classifier() {
    let mut scenario = Scenario::embedded_ci();
    scenario.spec.drive.frames = 80;
    let world = World::generate(&scenario.spec.world);
    let mut sim = Simulator::new(&world, &scenario.spec).expect("a graphics adapter");
    let (train_routes, eval_routes) = routes(2, 1);
    let cfg = SegTrainConfig {
        width: 160,
        height: 100,
        steps: 250,
        learning_rate: 3e-3,
        schedule: Schedule::WarmupCosine {
            warmup_steps: 15,
            final_fraction: 0.02,
            hold_steps: 0,
        },
        seed: 7,
        ..SegTrainConfig::lean()
    };
    let sample = |f: &sim::Frame| SegSample {
        rgb: resize_rgb(
            &f.image.rgb,
            f.image.width as usize,
            f.image.height as usize,
            cfg.width,
            cfg.height,
        ),
        label: resize_label(
            &f.image.label_with_sky(),
            f.image.width as usize,
            f.image.height as usize,
            cfg.width,
            cfg.height,
        ),
    };
    let mut training = Vec::new();
    for (k, r) in train_routes.iter().enumerate() {
        let d = sim.drive(*r, k as u64);
        for i in (0..d.frames.len()).step_by(2) {
            training.push(sample(&sim.frame(&d, i, k as u64).expect("frame")));
        }
    }
    let d = sim.drive(eval_routes[0], 9);
    let held_out: Vec<sim::Frame> = (0..d.frames.len())
        .step_by(4)
        .map(|i| sim.frame(&d, i, 9).expect("frame"))
        .collect();
    let (model, losses) = train(&training, &cfg);
    let first: f32 = losses[..10].iter().sum::<f32>() / 10.0;
    let last: f32 = losses[losses.len() - 10..].iter().sum::<f32>() / 10.0;
    assert!(last < 0.6 * first, "the loss falls: {first} -> {last}");
    let colour = ColourClassifier::fit(&training);
    let (mut net, mut base) = (ConfusionMatrix::default(), ConfusionMatrix::default());
    // The sky as the network calls it, and where the label image has it.
    let (mut sky, mut sky_right) = (0usize, 0usize);
    for f in &held_out {
        let (w, h) = (f.image.width as usize, f.image.height as usize);
        let labels = segment(&model, &cfg, &f.image.rgb, w, h);
        let truth = f.image.label_with_sky();
        sky += labels.iter().filter(|&&l| l == sim::SKY_LABEL).count();
        sky_right += labels
            .iter()
            .zip(&truth)
            .filter(|&(&l, &t)| l == sim::SKY_LABEL && t == sim::SKY_LABEL)
            .count();
        net.add(
            &f.image.label,
            &labels.into_iter().map(sim::sky_as_void).collect::<Vec<u8>>(),
        );
        base.add(&f.image.label, &colour.segment(&f.image.rgb));
    }
    eprintln!("sky: {sky} pixels, {sky_right} of them the sky");
    assert!(
        sky > 0 && sky_right as f64 > 0.9 * sky as f64,
        "the sky is told apart: {sky_right} of {sky}"
    );
    let (miou_net, miou_colour) = (net.mean_iou().expect("net"), base.mean_iou().expect("colour"));
    eprintln!(
        "held-out mIoU: network {miou_net:.3}, colour classifier {miou_colour:.3}; accuracy {:.3} vs {:.3}",
        net.overall_accuracy().unwrap_or(0.0),
        base.overall_accuracy().unwrap_or(0.0)
    );
    for c in sim::Class::ALL {
        let f = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.3}"));
        eprintln!("  {:>8}: network {} colour {}", c.name(), f(net.iou(c)), f(base.iou(c)));
    }
    assert!(
        miou_net > 0.2 && miou_colour > 0.2,
        "both segment more than one class: {miou_net} {miou_colour}"
    );
    let (acc_net, acc_colour) = (
        net.overall_accuracy().expect("net"),
        base.overall_accuracy().expect("colour"),
    );
    assert!(
        acc_net > acc_colour,
        "the network beats the colour classifier: accuracy {acc_net:.3} vs {acc_colour:.3}"
    );
}
