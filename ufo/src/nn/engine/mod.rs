//! The training engine's dense half: 2D convolutions, batch normalisation and resizing on
//! padded NCHW activations, as burn custom ops with their own backward.
//!
//! - [`plane`]: the layout (a zero border around every plane);
//! - [`conv`]: the convolution kernels (forward, input and weight gradients; AVX-512, AVX2 and
//!   portable);
//! - [`winograd`]: Winograd's F(2x2, 3x3) for the 3x3 stride-1 passes on AVX2;
//! - [`norm`]: batch normalisation and ReLU, fused, on planes and on rows;
//! - [`resize`]: bilinear resizing;
//! - [`ops`]: the burn custom ops over all of them, with their backward;
//! - [`layers`]: the layers the networks use (`ConvBnRelu`, heads, resizing, BEV scatter).

pub mod conv;
pub mod layers;
pub mod norm;
pub mod ops;
pub mod plane;
pub mod profile;
pub mod resize;
pub mod winograd;
