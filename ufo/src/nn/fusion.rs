//! The UFO fusion network (section III-B): simplified PointNet voxel encoder, LiDAR and image
//! sparse 3D U-Nets with attentive fusion after every encoder level, BEV compression and a 2D
//! U-Net with a 1x1 head to K logits; and the ablation variants of Tables II and III.
//!
//! # Shapes
//! voxels `[V]` (from [`crate::voxel::voxelise`]) -> logits `[B, K, H, W]`, rows along x and
//! columns along y as [`sim::BevGrid`].
//!
//! # Levels
//! Level 0 is the voxel grid; encoder level l (1..=4) is one strided SparseConv (kernel 2,
//! stride 2) from level l-1 then two SubMConv (LiDAR) or one (image). Decoder level l (3..=0):
//! the inverse conv of that stride (the cached rulebook transposed) back to level l, plus the
//! encoder's features of level l (residual skip), then one SubMConv.

use std::sync::Arc;

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Distribution, IndexingUpdateOp};
use serde::{Deserialize, Serialize};
use sim::scenario::spec::PipelinePreset;
use sim::{BevGrid, Class};

use crate::crop::HeightCrop;
use crate::nn::engine::layers::{ConvBnRelu, bn_relu_padded, bn_relu_rows, conv_head, resize_padded, scatter_rows};
use crate::nn::sparse::{ActiveSet, Rulebook, sparse_conv};
use crate::voxel::{VoxelConfig, Voxels};

/// The network variants of Tables I-III.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// The full method: two streams, attentive fusion after every encoder level.
    Ufo,
    /// No image stream (the BEVNet-like baseline).
    LidarOnly,
    /// Image features concatenated to the point features before one network.
    EarlyFusion,
    /// Fusion at every encoder level, without channel attention.
    NoAttention,
    /// Fusion only at the last decoder layer.
    NoMultiscale,
}

impl Variant {
    pub const ALL: [Variant; 5] = [
        Variant::Ufo,
        Variant::LidarOnly,
        Variant::EarlyFusion,
        Variant::NoAttention,
        Variant::NoMultiscale,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Ufo => "ufo",
            Variant::LidarOnly => "lidar_only",
            Variant::EarlyFusion => "early_fusion",
            Variant::NoAttention => "no_attention",
            Variant::NoMultiscale => "no_multiscale",
        }
    }

    pub fn parse(s: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == s)
    }

    fn two_streams(self) -> bool {
        !matches!(self, Variant::LidarOnly | Variant::EarlyFusion)
    }
}

/// A named configuration of the network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetConfig {
    pub preset: String,
    pub voxel: VoxelConfig,
    /// Voxel feature channels C (PointNet and image encoder outputs). Paper: 64.
    pub channels: usize,
    /// Channels of the 3D encoder levels 1..=4.
    pub levels: [usize; 4],
    /// Channels of the 2D U-Net levels.
    pub unet2d: [usize; 4],
    /// Channels of the image feature map sampled at the points.
    pub image_channels: usize,
    pub variant: Variant,
}

impl NetConfig {
    /// A preset: `paper` (0.1 x 0.1 x 0.2 m voxels, (512, 512, 40), N = 10, C = 64), `lean`
    /// (0.2 x 0.2 x 0.4 m, (256, 256, 20), N = 10, C = 32, lighter levels) or `ci` (0.4 x 0.4 x
    /// 0.8 m, (128, 128, 10), N = 5, C = 16).
    pub fn preset(preset: PipelinePreset, image_channels: usize, variant: Variant) -> NetConfig {
        let grid = BevGrid::for_preset(preset);
        let (name, height, n, c, levels, unet2d) = match preset {
            PipelinePreset::Paper => ("paper", 0.2, 10, 64, [64, 96, 128, 128], [64, 96, 128, 192]),
            PipelinePreset::Lean => ("lean", 0.4, 10, 32, [32, 48, 64, 64], [24, 32, 64, 96]),
            PipelinePreset::Ci => ("ci", 0.8, 5, 16, [16, 24, 32, 32], [16, 24, 32, 48]),
        };
        NetConfig {
            preset: name.into(),
            voxel: VoxelConfig {
                grid,
                z_range_m: (-3.0, 5.0),
                crop: HeightCrop::Fixed,
                voxel_height_m: height,
                max_points: n,
            },
            channels: c,
            levels,
            unet2d,
            image_channels,
            variant,
        }
    }

    /// The same network on heights measured by `crop` (the pseudo-labels' crop).
    pub fn with_crop(mut self, crop: HeightCrop) -> NetConfig {
        self.voxel.crop = crop;
        self
    }

    /// Checks a configuration read from a file: it must be a preset's (for its variant, image
    /// channels and height crop), so that a foreign or edited `config.json` is an error, not a
    /// panic.
    pub fn check(&self) -> Result<(), String> {
        let preset = match self.preset.as_str() {
            "paper" => PipelinePreset::Paper,
            "lean" => PipelinePreset::Lean,
            "ci" => PipelinePreset::Ci,
            other => {
                return Err(format!(
                    "field `preset` = {other:?}: expected \"paper\", \"lean\" or \"ci\""
                ));
            }
        };
        if !(1..=4096).contains(&self.image_channels) {
            return Err(format!(
                "field `image_channels` = {}: must be in [1, 4096]",
                self.image_channels
            ));
        }
        let expected = NetConfig::preset(preset, self.image_channels, self.variant).with_crop(self.voxel.crop);
        if *self != expected {
            return Err(format!(
                "differs from the `{}` preset: {self:?}, expected {expected:?}",
                self.preset
            ));
        }
        Ok(())
    }

    /// Channels per 3D level 0..=4 of a stream.
    fn stream_channels(&self, input: usize) -> [usize; 5] {
        [input, self.levels[0], self.levels[1], self.levels[2], self.levels[3]]
    }
}

/// Active sets and rulebooks of one batch, built once and shared by every layer (the decoder's
/// inverse convs reuse the encoder's rulebooks transposed).
pub struct Geometry {
    pub batch: usize,
    pub sets: Vec<ActiveSet>,
    pub subm: Vec<Arc<Rulebook>>,
    pub down: Vec<Arc<Rulebook>>,
    pub up: Vec<Arc<Rulebook>>,
    /// Batch index per voxel and level.
    pub batch_of: Vec<Vec<i64>>,
    /// Dense cell (b * H * W + x * W + y) of each pillar, and the voxel-to-pillar rulebook.
    pub pillar_cells: Arc<Vec<u32>>,
    pub pillars: Arc<Rulebook>,
}

impl Geometry {
    pub fn new(v: &Voxels, cfg: &VoxelConfig) -> Geometry {
        let [h, w, d] = cfg.dims();
        let mut sets = vec![ActiveSet::new(v.coords.clone())];
        let mut down = Vec::new();
        for _ in 0..4 {
            let (coarse, rules) = Rulebook::downsample(sets.last().expect("level"));
            sets.push(coarse);
            down.push(Arc::new(rules));
        }
        let subm = sets.iter().map(|s| Arc::new(Rulebook::submanifold(s))).collect();
        let up = down.iter().map(|r| Arc::new(r.transposed())).collect();
        let batch_of = sets
            .iter()
            .map(|s| s.coords.iter().map(|c| c[0] as i64).collect())
            .collect();
        let (pillars, rules) = Rulebook::pillars(&sets[0], d);
        let pillar_cells = Arc::new(
            pillars
                .iter()
                .map(|p| (p[0] as usize * h * w + p[1] as usize * w + p[2] as usize) as u32)
                .collect(),
        );
        Geometry {
            batch: v.batch,
            sets,
            subm,
            down,
            up,
            batch_of,
            pillar_cells,
            pillars: Arc::new(rules),
        }
    }
}

fn ints(v: &[i64], device: &Device) -> Tensor<1, Int> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), device)
}

/// A sparse conv (any rulebook), BatchNorm, ReLU.
#[derive(Module, Debug)]
pub struct SparseLayer {
    weight: Param<Tensor<3>>,
    bn: BatchNorm,
}

impl SparseLayer {
    fn new(offsets: usize, c_in: usize, c_out: usize, device: &Device) -> SparseLayer {
        let bound = (6.0 / (offsets * c_in) as f64).sqrt();
        let w = Tensor::random([offsets, c_in, c_out], Distribution::Uniform(-bound, bound), device);
        SparseLayer {
            weight: Param::from_tensor(w),
            bn: BatchNormConfig::new(c_out).init(device),
        }
    }

    fn forward(&self, x: Tensor<2>, rules: &Arc<Rulebook>) -> Tensor<2> {
        bn_relu_rows(&self.bn, sparse_conv(x, self.weight.val(), rules))
    }
}

/// Linear, BatchNorm, ReLU on rows.
#[derive(Module, Debug)]
pub struct LinearBnRelu {
    linear: Linear,
    bn: BatchNorm,
}

impl LinearBnRelu {
    fn new(c_in: usize, c_out: usize, device: &Device) -> LinearBnRelu {
        LinearBnRelu {
            linear: LinearConfig::new(c_in, c_out).init(device),
            bn: BatchNormConfig::new(c_out).init(device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        bn_relu_rows(&self.bn, self.linear.forward(x))
    }
}

/// One modality's sparse 3D U-Net.
#[derive(Module, Debug)]
pub struct Stream {
    down: Vec<SparseLayer>,
    enc_a: Vec<SparseLayer>,
    /// The LiDAR stream's second SubMConv per level (empty for the image stream).
    enc_b: Vec<SparseLayer>,
    up: Vec<SparseLayer>,
    dec: Vec<SparseLayer>,
}

impl Stream {
    fn new(ch: [usize; 5], two_subm: bool, device: &Device) -> Stream {
        Stream {
            down: (0..4).map(|l| SparseLayer::new(8, ch[l], ch[l + 1], device)).collect(),
            enc_a: (0..4)
                .map(|l| SparseLayer::new(27, ch[l + 1], ch[l + 1], device))
                .collect(),
            enc_b: if two_subm {
                (0..4)
                    .map(|l| SparseLayer::new(27, ch[l + 1], ch[l + 1], device))
                    .collect()
            } else {
                Vec::new()
            },
            up: (0..4).map(|l| SparseLayer::new(8, ch[l + 1], ch[l], device)).collect(),
            dec: (0..4).map(|l| SparseLayer::new(27, ch[l], ch[l], device)).collect(),
        }
    }

    /// Encoder level `l + 1` from level `l`.
    fn encode(&self, l: usize, x: Tensor<2>, g: &Geometry) -> Tensor<2> {
        let y = self.enc_a[l].forward(self.down[l].forward(x, &g.down[l]), &g.subm[l + 1]);
        match self.enc_b.get(l) {
            Some(b) => b.forward(y, &g.subm[l + 1]),
            None => y,
        }
    }

    /// Decoder from the deepest level back to level 0 with the skips of levels 0..=3.
    fn decode(&self, deepest: Tensor<2>, skips: &[Tensor<2>], g: &Geometry) -> Tensor<2> {
        let mut d = deepest;
        for l in (0..4).rev() {
            d = self.up[l].forward(d, &g.up[l]) + skips[l].clone();
            d = self.dec[l].forward(d, &g.subm[l]);
        }
        d
    }
}

/// Attentive fusion: concatenate, sparse conv, channel attention, add back to each modality.
#[derive(Module, Debug)]
pub struct Fusion {
    conv: SparseLayer,
    fc1: Option<Linear>,
    fc2: Option<Linear>,
}

impl Fusion {
    fn new(c: usize, attention: bool, device: &Device) -> Fusion {
        let hidden = (c / 4).max(4);
        Fusion {
            conv: SparseLayer::new(27, 2 * c, c, device),
            fc1: attention.then(|| LinearConfig::new(c, hidden).init(device)),
            fc2: attention.then(|| LinearConfig::new(hidden, c).init(device)),
        }
    }

    fn forward(&self, lidar: Tensor<2>, image: Tensor<2>, level: usize, g: &Geometry) -> (Tensor<2>, Tensor<2>) {
        let device = lidar.device();
        let mut f = self
            .conv
            .forward(Tensor::cat(vec![lidar.clone(), image.clone()], 1), &g.subm[level]);
        if let (Some(fc1), Some(fc2)) = (&self.fc1, &self.fc2) {
            // Channel attention from each sample's mean feature (squeeze and excitation).
            let batch = &g.batch_of[level];
            let mut counts = vec![0.0f32; g.batch];
            for &b in batch {
                counts[b as usize] += 1.0;
            }
            let mut pool = vec![0.0f32; g.batch * batch.len()];
            for (i, &b) in batch.iter().enumerate() {
                pool[b as usize * batch.len() + i] = 1.0 / counts[b as usize];
            }
            let pool = Tensor::<2>::from_data(TensorData::new(pool, [g.batch, batch.len()]), &device);
            let squeezed = pool.matmul(f.clone());
            let attention = sigmoid(fc2.forward(relu(fc1.forward(squeezed))));
            f = f * attention.select(0, ints(batch, &device));
        }
        (lidar + f.clone(), image + f)
    }
}

/// The 2D U-Net: four levels of two 3x3 conv-BN-ReLU, strided conv down, bilinear up with
/// skips, and the 1x1 head.
#[derive(Module, Debug)]
pub struct Unet2d {
    enc: Vec<ConvBnRelu>,
    down: Vec<ConvBnRelu>,
    dec: Vec<ConvBnRelu>,
    head: Conv2d,
}

impl Unet2d {
    pub fn new(ch: [usize; 4], device: &Device) -> Unet2d {
        let mut enc = Vec::new();
        for &c in &ch {
            enc.push(ConvBnRelu::new(c, c, 3, 1, 1, device));
            enc.push(ConvBnRelu::new(c, c, 3, 1, 1, device));
        }
        let down = (0..3)
            .map(|l| ConvBnRelu::new(ch[l], ch[l + 1], 3, 2, 1, device))
            .collect();
        let mut dec = Vec::new();
        for l in 0..3 {
            dec.push(ConvBnRelu::new(ch[l + 1] + ch[l], ch[l], 3, 1, 1, device));
            dec.push(ConvBnRelu::new(ch[l], ch[l], 3, 1, 1, device));
        }
        Unet2d {
            enc,
            down,
            dec,
            head: Conv2dConfig::new([ch[0], Class::COUNT], [1, 1]).init(device),
        }
    }

    /// Multiply-adds times 2 of a forward on `[1, ch[0], h, w]`: every 3x3 convolution and the
    /// 1x1 head (BatchNorm, ReLU and the resizes are not counted).
    pub fn flops(ch: [usize; 4], h: usize, w: usize) -> u64 {
        let conv = |ci: usize, co: usize, level: usize| 2 * 9 * ci * co * (h >> level) * (w >> level);
        let mut f = 2 * ch[0] * Class::COUNT * h * w;
        for l in 0..4 {
            f += 2 * conv(ch[l], ch[l], l);
            if l > 0 {
                f += conv(ch[l - 1], ch[l], l);
            }
            if l < 3 {
                f += conv(ch[l + 1] + ch[l], ch[l], l) + conv(ch[l], ch[l], l);
            }
        }
        f as u64
    }

    /// The engine's forward: padded NCHW `[B, C0, H + 2, W + 2]` -> logits `[B, K, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut skips = Vec::new();
        let mut y = x;
        for l in 0..4 {
            if l > 0 {
                y = self.down[l - 1].forward_padded(y); // [B, c_l, H / 2^l + 2, ..]
            }
            y = self.enc[2 * l + 1].forward_padded(self.enc[2 * l].forward_padded(y));
            skips.push(y.clone());
        }
        for l in (0..3).rev() {
            let [_, _, h, w] = skips[l].dims();
            let up = resize_padded(y, [h - 2, w - 2]);
            let cat = Tensor::cat(vec![up, skips[l].clone()], 1); // [B, c_{l+1} + c_l, ..]
            y = self.dec[2 * l + 1].forward_padded(self.dec[2 * l].forward_padded(cat));
        }
        conv_head(&self.head, y)
    }

    /// The same network on burn's own ops, unpadded NCHW: the reference the engine is tested
    /// against (and what checkpoints were trained with before the engine).
    pub fn forward_reference(&self, x: Tensor<4>) -> Tensor<4> {
        let mut skips = Vec::new();
        let mut y = x;
        for l in 0..4 {
            if l > 0 {
                y = self.down[l - 1].forward(y);
            }
            y = self.enc[2 * l + 1].forward(self.enc[2 * l].forward(y));
            skips.push(y.clone());
        }
        for l in (0..3).rev() {
            let [_, _, h, w] = skips[l].dims();
            let up = interpolate(
                y,
                InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([h, w]),
            );
            y = self.dec[2 * l + 1].forward(self.dec[2 * l].forward(Tensor::cat(vec![up, skips[l].clone()], 1)));
        }
        self.head.forward(y)
    }
}

/// The whole network.
#[derive(Module, Debug)]
pub struct FusionNet {
    pointnet: LinearBnRelu,
    image_encoder: Option<LinearBnRelu>,
    lidar: Stream,
    image: Option<Stream>,
    fusion: Vec<Fusion>,
    /// BEV compression: one weight per height level, the first 2D layer over C x D channels.
    bev_weight: Param<Tensor<3>>,
    bev_bn: BatchNorm,
    unet: Unet2d,
    #[module(skip)]
    pub config: NetConfig,
}

impl FusionNet {
    pub fn new(config: &NetConfig, device: &Device) -> FusionNet {
        let (c, v) = (config.channels, config.variant);
        let uses_image = v != Variant::LidarOnly;
        let lidar_input = if v == Variant::EarlyFusion { 2 * c } else { c };
        let ch = config.stream_channels(lidar_input);
        let fusion = match v {
            Variant::Ufo | Variant::NoAttention => {
                (1..=4).map(|l| Fusion::new(ch[l], v == Variant::Ufo, device)).collect()
            }
            Variant::NoMultiscale => vec![Fusion::new(c, true, device)],
            _ => Vec::new(),
        };
        let out = if v.two_streams() { 2 * c } else { ch[0] };
        let d = config.voxel.dims()[2];
        let bound = (6.0 / (d * out) as f64).sqrt();
        FusionNet {
            pointnet: LinearBnRelu::new(3, c, device),
            image_encoder: uses_image.then(|| LinearBnRelu::new(config.image_channels, c, device)),
            lidar: Stream::new(ch, true, device),
            image: v
                .two_streams()
                .then(|| Stream::new(config.stream_channels(c), false, device)),
            fusion,
            bev_weight: Param::from_tensor(Tensor::random(
                [d, out, config.unet2d[0]],
                Distribution::Uniform(-bound, bound),
                device,
            )),
            bev_bn: BatchNormConfig::new(config.unet2d[0]).init(device),
            unet: Unet2d::new(config.unet2d, device),
            config: config.clone(),
        }
    }

    /// Logits `[B, K, H, W]`.
    pub fn forward(&self, v: &Voxels, g: &Geometry) -> Tensor<4> {
        self.forward_timed(v, g).0
    }

    /// Logits with the dense part (BEV map, 2D U-Net) on burn's own ops: the reference the
    /// engine is tested against.
    pub fn forward_reference(&self, v: &Voxels, g: &Geometry) -> Tensor<4> {
        self.forward_with(v, g, true).0
    }

    /// Logits and the wall time of each stage in milliseconds: voxel encoders (PointNet and
    /// image features), 3D streams with fusion, BEV compression, 2D U-Net. The flex backend
    /// runs eagerly, so the times are those of the stages themselves.
    pub fn forward_timed(&self, v: &Voxels, g: &Geometry) -> (Tensor<4>, [f64; 4]) {
        self.forward_with(v, g, false)
    }

    fn forward_with(&self, v: &Voxels, g: &Geometry, reference: bool) -> (Tensor<4>, [f64; 4]) {
        let mut times = [0.0f64; 4];
        let mut t = std::time::Instant::now();
        let mut lap = |k: usize| {
            times[k] = t.elapsed().as_secs_f64() * 1e3;
            t = std::time::Instant::now();
        };
        let device = self.bev_weight.device();
        let n = self.config.voxel.max_points.max(1);
        let (h, w, _) = {
            let [h, w, d] = self.config.voxel.dims();
            (h, w, d)
        };
        let voxels = v.coords.len();
        let offsets = Tensor::<2>::from_data(TensorData::new(v.offsets.clone(), [v.offsets.len() / 3, 3]), &device);
        let gather: Vec<i64> = v.gather.iter().map(|&i| i as i64).collect();
        let c = self.config.channels;
        let lidar0 = self
            .pointnet
            .forward(offsets)
            .select(0, ints(&gather, &device))
            .reshape([voxels, n, c])
            .max_dim(1)
            .reshape([voxels, c]);
        let image0 = self.image_encoder.as_ref().map(|enc| {
            assert_eq!(
                v.image_channels, self.config.image_channels,
                "image feature channels differ from the network's"
            );
            enc.forward(Tensor::<2>::from_data(
                TensorData::new(v.image.clone(), [voxels, v.image_channels]),
                &device,
            ))
        });
        lap(0);
        let features = match (self.config.variant, image0) {
            (Variant::EarlyFusion, Some(i)) => self.lidar.decode_from(Tensor::cat(vec![lidar0, i], 1), g),
            (Variant::LidarOnly, _) | (_, None) => self.lidar.decode_from(lidar0, g),
            (variant, Some(i)) => {
                let image = self.image.as_ref().expect("image stream");
                let (mut l, mut im) = (lidar0, i);
                let (mut skips_l, mut skips_i) = (vec![l.clone()], vec![im.clone()]);
                for level in 0..4 {
                    l = self.lidar.encode(level, l, g);
                    im = image.encode(level, im, g);
                    if variant != Variant::NoMultiscale {
                        (l, im) = self.fusion[level].forward(l, im, level + 1, g);
                    }
                    if level < 3 {
                        skips_l.push(l.clone());
                        skips_i.push(im.clone());
                    }
                }
                let mut dl = self.lidar.decode(l, &skips_l, g);
                let mut di = image.decode(im, &skips_i, g);
                if variant == Variant::NoMultiscale {
                    (dl, di) = self.fusion[0].forward(dl, di, 0, g);
                }
                Tensor::cat(vec![dl, di], 1)
            }
        };
        lap(1);
        // BEV compression: (H, W, D, C) -> (H, W, C x D) and the first 2D layer, computed on
        // the occupied pillars only, then scattered into the dense map (empty cells zero).
        let pillars = sparse_conv(features, self.bev_weight.val(), &g.pillars); // [P, u0]
        if reference {
            let u0 = self.config.unet2d[0];
            let cells: Vec<i64> = g.pillar_cells.iter().map(|&c| c as i64).collect();
            let dense = Tensor::<2>::zeros([g.batch * h * w, u0], &device).select_assign(
                0,
                ints(&cells, &device),
                pillars,
                IndexingUpdateOp::Add,
            );
            let bev = relu(
                self.bev_bn
                    .forward(dense.reshape([g.batch, h, w, u0]).permute([0, 3, 1, 2])),
            );
            lap(2);
            let logits = self.unet.forward_reference(bev);
            lap(3);
            return (logits, times);
        }
        let dense = scatter_rows(pillars, g.pillar_cells.clone(), g.batch, h, w); // [B, u0, H + 2, W + 2]
        let bev = bn_relu_padded(&self.bev_bn, dense);
        lap(2);
        let logits = self.unet.forward(bev);
        lap(3);
        (logits, times)
    }

    /// Names of the stages of [`FusionNet::forward_timed`].
    pub const STAGES: [&'static str; 4] = ["voxel encoders", "3D streams + fusion", "BEV compression", "2D U-Net"];

    /// Class per cell, `[B * H * W]` row-major.
    pub fn predict(&self, v: &Voxels, g: &Geometry) -> Vec<u8> {
        self.predict_timed(v, g).0
    }

    /// [`FusionNet::predict`] with the stage times of [`FusionNet::forward_timed`] (the argmax
    /// counted in the 2D U-Net).
    pub fn predict_timed(&self, v: &Voxels, g: &Geometry) -> (Vec<u8>, [f64; 4]) {
        let (logits, mut times) = self.forward_timed(v, g);
        let t = std::time::Instant::now();
        let classes = classes_of(logits);
        times[3] += t.elapsed().as_secs_f64() * 1e3;
        (classes, times)
    }
}

/// The class of each cell of logits `[B, K, H, W]` (their argmax), `[B * H * W]` row-major.
pub fn classes_of(logits: Tensor<4>) -> Vec<u8> {
    logits
        .argmax(1)
        .into_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .expect("argmax data")
        .into_iter()
        .map(|c| c as u8)
        .collect()
}

impl Stream {
    /// Encoder and decoder of one stream without fusion.
    fn decode_from(&self, x: Tensor<2>, g: &Geometry) -> Tensor<2> {
        let mut skips = vec![x.clone()];
        let mut y = x;
        for level in 0..4 {
            y = self.encode(level, y, g);
            if level < 3 {
                skips.push(y.clone());
            }
        }
        self.decode(y, &skips, g)
    }
}
