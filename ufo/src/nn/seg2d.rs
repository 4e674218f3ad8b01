//! The image segmentation network that stands in for the paper's pre-trained DeepLabV3: a
//! small encoder (a two-layer stride-4 stem, then two strided conv stages), atrous pyramid
//! pooling (dilations 1, 2, 4) and a decoder with skips, trained here on rendered images and
//! their exact label images (training sequences only). Its penultimate feature map (32 channels
//! at a quarter of the input resolution) is what the fusion network's image stream samples.
//!
//! Training mirrors images left-right at random, weights the cross-entropy per class (rare
//! classes count more, [`class_weights`]), takes the loss at half the input resolution and
//! follows a warm-up and cosine learning-rate schedule; logits are upsampled bilinearly to the
//! image before the argmax. Measured on the default scenario (400 training images of 320 x 200,
//! 1,800 steps; images with sun shadows, per-sequence exposure, sensor noise and materials whose
//! colours overlap): see `SegTrainConfig::lean` and the README.
//!
//! It runs on the training engine's ops ([`SegNet::forward`]: padded planes, the fused
//! convolution, BatchNorm and ReLU, their own backward), 3.2-3.6x faster to train than on burn's
//! own ops ([`SegNet::forward_reference`], the reference it is tested against): its 600 steps
//! took 72 s on 2 cores against 240 s in one sitting of 2026-12-23 (`ufo/seg2d/*` benches).
//!
//! # Shapes
//! input `[B, 3, H, W]` (RGB in [0, 1]) -> logits and features `[B, K | 32, H/4, W/4]`.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use sim::{Class, UNKNOWN_LABEL, sky_as_void};

use crate::train::{Schedule, inverse_frequency_weights, label_counts};

pub use crate::nn::engine::layers::ConvBnRelu;
use crate::nn::engine::layers::{conv_head, pad_tensor, resize_padded, unpad_tensor};

/// The segmentation network.
#[derive(Module, Debug)]
pub struct SegNet {
    stem: ConvBnRelu,
    down: ConvBnRelu,
    enc1: ConvBnRelu,
    enc2: ConvBnRelu,
    aspp: Vec<ConvBnRelu>,
    fuse: ConvBnRelu,
    dec1: ConvBnRelu,
    dec2: ConvBnRelu,
    head: Conv2d,
}

/// Channels of the penultimate feature map.
pub const FEATURE_CHANNELS: usize = 32;

/// Classes the network tells apart: the ten and the sky ([`sim::SKY_LABEL`], trained on the label
/// image's `void` where its depth image has no surface), as a segmenter trained on RELLIS-3D's
/// ontology tells its `sky` from its `void`.
pub const SEG_CLASSES: usize = Class::COUNT + 1;

fn resize(x: Tensor<4>, hw: [usize; 2]) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size(hw),
    )
}

impl SegNet {
    /// A freshly initialised network.
    pub fn new(device: &Device) -> SegNet {
        SegNet {
            stem: ConvBnRelu::new(3, 16, 3, 2, 1, device),
            down: ConvBnRelu::new(16, 16, 3, 2, 1, device),
            enc1: ConvBnRelu::new(16, 32, 3, 2, 1, device),
            enc2: ConvBnRelu::new(32, 64, 3, 2, 1, device),
            aspp: [1, 2, 4]
                .iter()
                .map(|&d| ConvBnRelu::new(64, 32, 3, 1, d, device))
                .collect(),
            fuse: ConvBnRelu::new(96, 64, 1, 1, 1, device),
            dec1: ConvBnRelu::new(64 + 32, 32, 3, 1, 1, device),
            dec2: ConvBnRelu::new(32 + 16, FEATURE_CHANNELS, 3, 1, 1, device),
            head: Conv2dConfig::new([FEATURE_CHANNELS, SEG_CLASSES], [1, 1]).init(device),
        }
    }

    /// Logits and the penultimate features, both at a quarter of the input resolution, on the
    /// engine's ops (padded planes inside; unpadded NCHW in and out).
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let s1 = self.down.forward_padded(self.stem.forward_padded(pad_tensor(x))); // [B, 16, H/4 + 2, W/4 + 2]
        let s2 = self.enc1.forward_padded(s1.clone()); // [B, 32, H/8 + 2, ..]
        let s3 = self.enc2.forward_padded(s2.clone()); // [B, 64, H/16 + 2, ..]
        let pyramid: Vec<Tensor<4>> = self.aspp.iter().map(|a| a.forward_padded(s3.clone())).collect();
        let y = self.fuse.forward_padded(Tensor::cat(pyramid, 1)); // [B, 64, H/16 + 2, ..]
        let [_, _, h2, w2] = s2.dims();
        let y = self
            .dec1
            .forward_padded(Tensor::cat(vec![resize_padded(y, [h2 - 2, w2 - 2]), s2], 1));
        let [_, _, h1, w1] = s1.dims();
        let features = self
            .dec2
            .forward_padded(Tensor::cat(vec![resize_padded(y, [h1 - 2, w1 - 2]), s1], 1));
        (conv_head(&self.head, features.clone()), unpad_tensor(features))
    }

    /// [`SegNet::forward`] on burn's own ops: the reference the engine is tested against.
    pub fn forward_reference(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let s1 = self.down.forward(self.stem.forward(x)); // [B, 16, H/4, W/4]
        let s2 = self.enc1.forward(s1.clone()); // [B, 32, H/8, W/8]
        let s3 = self.enc2.forward(s2.clone()); // [B, 64, H/16, W/16]
        let pyramid: Vec<Tensor<4>> = self.aspp.iter().map(|a| a.forward(s3.clone())).collect();
        let y = self.fuse.forward(Tensor::cat(pyramid, 1)); // [B, 64, H/16, W/16]
        let [_, _, h2, w2] = s2.dims();
        let y = self.dec1.forward(Tensor::cat(vec![resize(y, [h2, w2]), s2], 1)); // [B, 32, H/8, W/8]
        let [_, _, h1, w1] = s1.dims();
        let features = self.dec2.forward(Tensor::cat(vec![resize(y, [h1, w1]), s1], 1)); // [B, 32, H/4, W/4]
        (self.head.forward(features.clone()), features)
    }
}

/// One training image at the network's resolution.
#[derive(Clone, Debug)]
pub struct SegSample {
    /// RGB, row-major, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Class index per pixel, [`sim::SKY_LABEL`] for the sky (`UNKNOWN_LABEL` ignored).
    pub label: Vec<u8>,
}

/// Training settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegTrainConfig {
    /// Input size; images are box-filtered to it.
    pub width: usize,
    pub height: usize,
    pub steps: usize,
    /// Images per step.
    pub batch: usize,
    /// Adam's peak learning rate.
    pub learning_rate: f64,
    pub schedule: Schedule,
    /// Exponent of the inverse-frequency class weights ([`class_weights`]): 0 weighs every
    /// class alike, 1 fully balances them.
    pub class_weight_power: f32,
    pub seed: u64,
}

impl SegTrainConfig {
    /// The lean configuration: 320 x 200 input, 1,800 steps of 4 images, Adam 2e-3 with 5%
    /// warm-up and a cosine to 2%, class weights (median / frequency)^0.25.
    ///
    /// 1,800 steps rather than 600 (2026-12-24, the default scenario's recordings, seed 42, the
    /// 11-output network): held-out mIoU 56.5 against 54.7 (1,200: 56.4; seed 43: 55.5 against
    /// 54.5, 1,200: 54.2; accuracy 92.8 / 93.0 against 92.3 / 92.2), and the pseudo-labels
    /// it gives, against the world truth (`ufo-bench pseudo-label --seg-steps N`): the
    /// evaluation sequence 43.4 against 41.8 mIoU, the four training sequences 43.0, 43.0, 54.4,
    /// 52.0 against 40.8, 39.1, 41.8, 42.3 (1,200: 41.8, 41.0, 50.9, 49.9): the labels the
    /// fusion networks learn from, on the images the network was trained on every second
    /// frame of, as the paper's segmenter was pre-trained on its dataset's images. 212 s
    /// against about 70 s. Tried beside it and not kept (held-out mIoU, seeds 42 / 43, 600
    /// steps; 54.7 / 54.5 without): random exposure and white balance on the training images,
    /// as the sequences' own (53.9 / 52.8); every training frame instead of every second (800
    /// images, 52.0 / 54.6); a decoder stage and the logits at half the input resolution
    /// (55.0 / 55.9, accuracy +0.7, 1.35 times the training time; at 1,200 steps 55.1).
    ///
    /// 600 steps rather than 300: on the default scenario, seed 42, held-out mIoU 55.7 against
    /// 50.4 (static 39 against 20, rubble 36 against 19, dirt 74 against 68 IoU), for twice the
    /// training time (632 against 271 s in a slow sitting, 2026-12-18; about 140 against 70 s
    /// in a normal one). Over seeds 42-45 (`ufo-bench pseudo-label --seg-seed`, a Zen 3 EPYC,
    /// 124-130 s each): 55.5 ± 1.1 (55.4, 56.8, 54.2, 55.4).
    ///
    /// Chosen on the default scenario's recordings (held-out mIoU on the unseen world, mean of
    /// training seeds 42 and 43): the configuration before (160 x 100 input, one stride-2
    /// stem layer, constant rate, power 0.5) 45.7; with the schedule 49.0; with power 0.25
    /// 50.2 (1: 45.2, 0: 44.4: rubble over- and bush under-predicted); mirrored test-time
    /// averaging +0.4 (not kept); 600 steps at 160 x 100 50.5 in 83 s. This configuration:
    /// 52.2 ± 1.6 over seeds 42-45 (50.2, 54.0, 51.9, 52.7; 65-75 s each) against 41.0 ± 6.2
    /// for the one before (47.2, 44.2, 32.9, 39.8; 42 s). A peak rate of 3e-3 gave the same.
    pub fn lean() -> SegTrainConfig {
        SegTrainConfig {
            width: 320,
            height: 200,
            steps: 0,
            batch: 4,
            learning_rate: 2e-3,
            schedule: Schedule::WarmupCosine {
                warmup_steps: 0,
                final_fraction: 0.02,
                hold_steps: 0,
            },
            class_weight_power: 0.25,
            seed: 42,
        }
        // The steps and the warm-up set here, once.
        .with_steps(1800)
    }

    /// The same with `steps` steps, the warm-up kept at 5% of them.
    pub fn with_steps(self, steps: usize) -> SegTrainConfig {
        let final_fraction = match self.schedule {
            Schedule::WarmupCosine { final_fraction, .. } => final_fraction,
            Schedule::Constant => 1.0,
        };
        SegTrainConfig {
            steps,
            schedule: Schedule::WarmupCosine {
                warmup_steps: (steps / 20).max(1),
                final_fraction,
                hold_steps: 0,
            },
            ..self
        }
    }
}

/// Box-filters an RGB image down (or nearest up) to `w x h`.
pub fn resize_rgb(rgb: &[u8], src_w: usize, src_h: usize, w: usize, h: usize) -> Vec<u8> {
    let mut out = vec![0u8; w * h * 3];
    for y in 0..h {
        let (y0, y1) = (y * src_h / h, ((y + 1) * src_h / h).max(y * src_h / h + 1).min(src_h));
        for x in 0..w {
            let (x0, x1) = (x * src_w / w, ((x + 1) * src_w / w).max(x * src_w / w + 1).min(src_w));
            let mut acc = [0u32; 3];
            for sy in y0..y1 {
                for sx in x0..x1 {
                    for c in 0..3 {
                        acc[c] += rgb[(sy * src_w + sx) * 3 + c] as u32;
                    }
                }
            }
            let n = ((y1 - y0) * (x1 - x0)) as u32;
            for c in 0..3 {
                out[(y * w + x) * 3 + c] = (acc[c] / n) as u8;
            }
        }
    }
    out
}

/// Nearest-neighbour resize of a label image.
pub fn resize_label(label: &[u8], src_w: usize, src_h: usize, w: usize, h: usize) -> Vec<u8> {
    (0..w * h)
        .map(|i| label[((i / w) * src_h / h) * src_w + (i % w) * src_w / w])
        .collect()
}

fn input_tensor(samples: &[&SegSample], w: usize, h: usize, device: &Device) -> Tensor<4> {
    let mut data = Vec::with_capacity(samples.len() * 3 * w * h);
    for s in samples {
        for c in 0..3 {
            data.extend((0..w * h).map(|i| s.rgb[i * 3 + c] as f32 / 255.0));
        }
    }
    Tensor::from_data(TensorData::new(data, [samples.len(), 3, h, w]), device)
}

/// Per-class loss weights from the training labels: (median frequency / frequency)^`power`
/// ([`inverse_frequency_weights`]: clamped to [0.25, 4], classes absent from the training set
/// get 1). Rare classes such as puddles and people would otherwise barely move the loss;
/// weighed too much, they are predicted where they are not (rubble on dirt).
pub fn class_weights(samples: &[SegSample], power: f32) -> [f32; SEG_CLASSES] {
    inverse_frequency_weights(&label_counts(samples.iter().map(|s| s.label.as_slice())), power)
}

/// Mirrors an image sample left-right.
fn flipped(s: &SegSample, w: usize, h: usize) -> SegSample {
    let mut out = s.clone();
    for y in 0..h {
        for x in 0..w {
            let (d, src) = (y * w + x, y * w + (w - 1 - x));
            out.rgb[d * 3..d * 3 + 3].copy_from_slice(&s.rgb[src * 3..src * 3 + 3]);
            out.label[d] = s.label[src];
        }
    }
    out
}

/// Trains the network; returns it in evaluation mode and the losses. Each sample of a batch is
/// mirrored left-right with probability 1/2; the loss is cross-entropy weighted per class by
/// [`class_weights`], at half the input resolution (labels sampled nearest at even pixels,
/// logits upsampled bilinearly): a quarter of the cost of the full resolution, and the same
/// scores in a trial (50.4 against 50.9 held-out mIoU, two seeds each).
pub fn train(samples: &[SegSample], cfg: &SegTrainConfig) -> (SegNet, Vec<f32>) {
    use burn::optim::{AdamConfig, GradientsParams};
    assert!(!samples.is_empty(), "training needs images");
    let device = Device::flex().autodiff();
    let mut model = crate::nn::seeded(&device, cfg.seed, || SegNet::new(&device));
    let mut optim = AdamConfig::new().init();
    let (w, h, k) = (cfg.width, cfg.height, SEG_CLASSES);
    let weights = class_weights(samples, cfg.class_weight_power);
    let (lw, lh) = (w / 2, h / 2);
    let mut losses = Vec::new();
    let mut state = cfg.seed;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        state >> 33
    };
    for step in 0..cfg.steps {
        let batch: Vec<SegSample> = (0..cfg.batch)
            .map(|_| {
                let s = &samples[next() as usize % samples.len()];
                if next() & 1 == 1 { flipped(s, w, h) } else { s.clone() }
            })
            .collect();
        let refs: Vec<&SegSample> = batch.iter().collect();
        let x = input_tensor(&refs, w, h, &device);
        let mut target = vec![0.0f32; batch.len() * k * lw * lh];
        let mut total = 0.0f32;
        for (b, s) in batch.iter().enumerate() {
            for i in 0..lw * lh {
                let l = s.label[(i / lw) * 2 * w + (i % lw) * 2];
                if l != UNKNOWN_LABEL && (l as usize) < k {
                    target[(b * k + l as usize) * lw * lh + i] = weights[l as usize];
                    total += weights[l as usize];
                }
            }
        }
        let target = Tensor::<4>::from_data(TensorData::new(target, [batch.len(), k, lh, lw]), &device);
        let logits = resize(model.forward(x).0, [lh, lw]);
        let loss = (log_softmax(logits, 1) * target).sum().neg() / total.max(1.0);
        losses.push(loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(cfg.schedule.rate(cfg.learning_rate, step, cfg.steps), model, grads);
    }
    (model.valid(), losses)
}

/// Class per pixel at `width x height` from the logits `[1, K, h, w]` of one image: the logits
/// are upsampled bilinearly before the argmax (smoother boundaries than resizing labels).
///
/// Written by hand: the upsampling and the argmax fused per pixel, rows in parallel, with the
/// arithmetic of burn's bilinear `interpolate` (corners aligned, coordinates in f64, weights and
/// sums in f32, in its order), so the labels are those of `interpolate` then `argmax` (tested)
/// without K full-resolution planes in between (17 ms a 640 x 400 frame that way, most of a
/// segmentation).
fn labels_at(logits: Tensor<4>, width: usize, height: usize) -> Vec<u8> {
    use rayon::prelude::*;
    let [_, k, h, w] = logits.dims();
    let chw = logits
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("logit data");
    // Channels last: the K values of a tap side by side.
    let mut data = vec![0.0f32; chw.len()];
    for (c, plane) in chw.chunks_exact(h * w).enumerate() {
        for (p, &v) in plane.iter().enumerate() {
            data[p * k + c] = v;
        }
    }
    let ratio = |n: usize, out: usize| (n as f64 - 1.0) / (out.max(1) - 1).max(1) as f64;
    // (low, high, weight) of an output coordinate along an axis of `n` inputs.
    let taps = |o: usize, r: f64, n: usize| {
        let c = o as f64 * r;
        let low = c.floor().max(0.0) as usize;
        (low, (low + 1).min(n - 1), (c - low as f64).max(0.0) as f32)
    };
    let (ry, rx) = (ratio(h, height), ratio(w, width));
    let xs: Vec<(usize, usize, f32)> = (0..width).map(|o| taps(o, rx, w)).collect();
    let mut out = vec![0u8; width * height];
    out.par_chunks_mut(width.max(1)).enumerate().for_each(|(oy, row)| {
        let (y0, y1, yw) = taps(oy, ry, h);
        for (o, &(x0, x1, xw)) in row.iter_mut().zip(&xs) {
            let at = |y: usize, x: usize| &data[(y * w + x) * k..(y * w + x + 1) * k];
            let (a, b, cc, d) = (at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1));
            let (mut best, mut arg) = (f32::NEG_INFINITY, 0u8);
            for c in 0..k {
                let v =
                    a[c] * (1.0 - xw) * (1.0 - yw) + b[c] * xw * (1.0 - yw) + cc[c] * (1.0 - xw) * yw + d[c] * xw * yw;
                if v > best {
                    (best, arg) = (v, c as u8);
                }
            }
            *o = arg;
        }
    });
    out
}

/// Segments one image (any size): resized to the network's input, labels back at full size
/// (a class index, or [`sim::SKY_LABEL`]).
pub fn segment(model: &SegNet, cfg: &SegTrainConfig, rgb: &[u8], width: usize, height: usize) -> Vec<u8> {
    let device = Device::flex();
    let sample = SegSample {
        rgb: resize_rgb(rgb, width, height, cfg.width, cfg.height),
        label: Vec::new(),
    };
    let (logits, _) = model.forward(input_tensor(&[&sample], cfg.width, cfg.height, &device));
    labels_at(logits, width, height)
}

/// The penultimate feature map of one image (`[h/4, w/4, 32]` of the network's input size), for
/// the fusion network's image stream; with `with_probabilities`, each position's softmax class
/// probabilities ([`SEG_CLASSES`] of them, from the same forward pass) follow its 32 features.
/// The probabilities are a function of the features (a 1 x 1 convolution, then the softmax),
/// but one the fusion network's few steps do not learn: given them, it keeps the classes the
/// image tells, `static` most (README, "Results").
pub fn image_features(
    model: &SegNet,
    cfg: &SegTrainConfig,
    rgb: &[u8],
    width: usize,
    height: usize,
    with_probabilities: bool,
) -> crate::voxel::FeatureMap {
    let device = Device::flex();
    let sample = SegSample {
        rgb: resize_rgb(rgb, width, height, cfg.width, cfg.height),
        label: Vec::new(),
    };
    let (logits, features) = model.forward(input_tensor(&[&sample], cfg.width, cfg.height, &device));
    let [_, f, fh, fw] = features.dims();
    let plane = fh * fw;
    let chw = features.into_data().try_into_vec::<f32>().expect("feature data");
    let k = if with_probabilities { SEG_CLASSES } else { 0 };
    let c = f + k;
    let mut hwc = vec![0.0f32; c * plane];
    for ch in 0..f {
        for p in 0..plane {
            hwc[p * c + ch] = chw[ch * plane + p];
        }
    }
    if with_probabilities {
        // The head is a 1 x 1 convolution of the features: its logits are at their positions.
        debug_assert_eq!(logits.dims(), [1, SEG_CLASSES, fh, fw]);
        let logits = logits
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("logit data");
        for p in 0..plane {
            let max = (0..k).map(|j| logits[j * plane + p]).fold(f32::NEG_INFINITY, f32::max);
            let out = &mut hwc[p * c + f..(p + 1) * c];
            for (j, o) in out.iter_mut().enumerate() {
                *o = (logits[j * plane + p] - max).exp();
            }
            let sum: f32 = out.iter().sum();
            out.iter_mut().for_each(|o| *o /= sum);
        }
    }
    crate::voxel::FeatureMap {
        width: fw,
        height: fh,
        channels: c,
        data: hwc,
    }
}

/// One-hot features of a label image, at `w x h` (nearest): the image features an oracle
/// segmenter gives the fusion network.
pub fn one_hot_features(label: &[u8], width: usize, height: usize, w: usize, h: usize) -> crate::voxel::FeatureMap {
    let small = resize_label(label, width, height, w, h);
    let k = Class::COUNT;
    let mut data = vec![0.0f32; w * h * k];
    for (p, &l) in small.iter().enumerate() {
        if (l as usize) < k {
            data[p * k + l as usize] = 1.0;
        }
    }
    crate::voxel::FeatureMap {
        width: w,
        height: h,
        channels: k,
        data,
    }
}

/// A per-pixel colour classifier (the baseline the network must beat): the most frequent
/// training class in each of 16^3 RGB bins.
#[derive(Clone, Debug)]
pub struct ColourClassifier {
    bins: Vec<u8>,
}

impl ColourClassifier {
    fn bin(p: &[u8]) -> usize {
        ((p[0] as usize >> 4) << 8) | ((p[1] as usize >> 4) << 4) | (p[2] as usize >> 4)
    }

    /// Fits on training pixels.
    pub fn fit(samples: &[SegSample]) -> ColourClassifier {
        let mut counts = vec![[0u32; Class::COUNT]; 4096];
        for s in samples {
            for (i, l) in s.label.iter().map(|&l| sky_as_void(l)).enumerate() {
                if (l as usize) < Class::COUNT {
                    counts[Self::bin(&s.rgb[i * 3..i * 3 + 3])][l as usize] += 1;
                }
            }
        }
        let fallback = (0..Class::COUNT)
            .max_by_key(|&c| counts.iter().map(|b| b[c] as u64).sum::<u64>())
            .unwrap_or(0) as u8;
        let bins = counts
            .iter()
            .map(|b| {
                if b.iter().all(|&v| v == 0) {
                    fallback
                } else {
                    (0..Class::COUNT).max_by_key(|&c| b[c]).unwrap_or(0) as u8
                }
            })
            .collect();
        ColourClassifier { bins }
    }

    /// Classifies every pixel.
    pub fn segment(&self, rgb: &[u8]) -> Vec<u8> {
        rgb.chunks_exact(3).map(|p| self.bins[Self::bin(p)]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fused upsampling and argmax gives the labels of burn's `interpolate` then `argmax`,
    /// up and down, on logits with close runners-up.
    #[test]
    fn labels_are_those_of_interpolate_then_argmax() {
        let device = Device::flex();
        let (k, h, w) = (Class::COUNT, 7, 11);
        let mut state = 12345u64;
        let data: Vec<f32> = (0..k * h * w)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                sim::rng::unit_f32(state) * 0.2
            })
            .collect();
        let logits = Tensor::<4>::from_data(TensorData::new(data, [1, k, h, w]), &device);
        for (width, height) in [(40, 23), (11, 7), (5, 3)] {
            let reference: Vec<u8> = resize(logits.clone(), [height, width])
                .argmax(1)
                .into_data()
                .convert::<i64>()
                .try_into_vec::<i64>()
                .expect("argmax")
                .into_iter()
                .map(|c| c as u8)
                .collect();
            assert_eq!(
                labels_at(logits.clone(), width, height),
                reference,
                "{width} x {height}"
            );
        }
    }

    /// With the probabilities, the features are the penultimate map's, then a distribution per
    /// position whose argmax is the class the logits give there.
    #[test]
    fn probabilities_follow_the_features_and_agree_with_the_logits() {
        let device = Device::flex();
        let model = crate::nn::seeded(&device, 3, || SegNet::new(&device));
        let cfg = SegTrainConfig {
            width: 64,
            height: 32,
            ..SegTrainConfig::lean()
        };
        let rgb: Vec<u8> = (0..64 * 32 * 3).map(|i| (i * 37 % 251) as u8).collect();
        let plain = image_features(&model, &cfg, &rgb, 64, 32, false);
        let with = image_features(&model, &cfg, &rgb, 64, 32, true);
        assert_eq!((plain.width, plain.height, plain.channels), (16, 8, FEATURE_CHANNELS));
        assert_eq!(
            (with.width, with.height, with.channels),
            (16, 8, FEATURE_CHANNELS + SEG_CLASSES)
        );
        let sample = SegSample {
            rgb: rgb.clone(),
            label: Vec::new(),
        };
        let (logits, _) = model.forward(input_tensor(&[&sample], 64, 32, &device));
        let argmax: Vec<i64> = logits
            .argmax(1)
            .into_data()
            .convert::<i64>()
            .try_into_vec::<i64>()
            .expect("argmax");
        assert_eq!(argmax.len(), 16 * 8);
        for (p, &class) in argmax.iter().enumerate() {
            let (a, b) = (
                &plain.data[p * FEATURE_CHANNELS..(p + 1) * FEATURE_CHANNELS],
                &with.data[p * with.channels..(p + 1) * with.channels],
            );
            assert_eq!(a, &b[..FEATURE_CHANNELS], "position {p}");
            let probs = &b[FEATURE_CHANNELS..];
            assert!(
                (probs.iter().sum::<f32>() - 1.0).abs() < 1e-5,
                "position {p}: {probs:?}"
            );
            assert!(probs.iter().all(|&q| q > 0.0), "position {p}: {probs:?}");
            let best = (0..SEG_CLASSES)
                .max_by(|&i, &j| probs[i].total_cmp(&probs[j]))
                .expect("classes");
            assert_eq!(best as i64, class, "position {p}: {probs:?}");
        }
    }
}
