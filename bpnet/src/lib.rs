//! BPNet (Kim et al. 2021, Sec. 3.5): a CNN from a target-rig image to the target rig's
//! blendshape weights, trained with
//! `L_b = λ_w |w_t − w̄_t|₁ + λ_r |I_t − R(V_t(w̄_t), M_t, p_t)|₁`.
//!
//! - [`BpNetConfig`] / [`BpNet`]: stride-2 4×4 convolutions with LeakyReLU, a dense hidden layer
//!   and a sigmoid head (weights are independent, so not a softmax). The 64² default
//!   (3→16→32→64→128, dense 2048→256→K) has 0.71 M parameters for K = 52 and costs 15.2 MFLOP
//!   per image. With [`BpNetConfig::patch_size`] a second tower of the same convolutions reads
//!   a region's patch (the mouth through its crop camera) beside the whole image; both towers'
//!   features meet in the dense layer.
//! - [`RenderingLoss`]: how `L_r` and `dL_r/dw̄` reach the network. This crate never renders: the
//!   pipeline supplies a provider (rig evaluation, rasterizer forward and backward, blendshape
//!   adjoint), and the trainer injects its gradient as [`injected_loss`]
//!   `sum(w̄ ⊙ stop_grad(g))`, computing the batch's providers in parallel.
//! - [`LossMode`]: `L_w` only, `L_r` only, or both (the paper's Table 3 ablation).
//! - [`BpTrainer`]: the training task for [`trainkit::train`] (same checkpoints, resume, logs and
//!   NaN guard as ReenactNet; [`BpTrainer::with_patches`] with [`Patches`], the patches of the
//!   same frames and their own `L_r`); [`WeightPredictor`]: a trained network for inference, which
//!   checks that the rig it is used with has the shapes it was trained on.
//!
//! ```
//! use bpnet::{BpNet, BpNetConfig};
//! use burn::tensor::Tensor;
//! let config = BpNetConfig {
//!     image_size: 16, channels: vec![4, 8], hidden: 16, outputs: 5, leaky_slope: 0.05, patch_size: Some(8),
//! };
//! let device = trainkit::cpu_device();
//! let net = BpNet::new(&config, 0, &device).unwrap();
//! let weights = net.forward(Tensor::zeros([2, 3, 16, 16], &device), Some(Tensor::zeros([2, 3, 8, 8], &device)));
//! assert_eq!(weights.dims(), [2, 5]);
//! ```

mod model;
mod train;

pub use model::{BpNet, BpNetConfig};
pub use train::{
    held_out, injected_loss, logit_barrier, mean_weights, BpTrainConfig, BpTrainer, HeldOut, LabelledImages,
    LossMode, Patches, RenderingLoss, WeightLoss, WeightPredictor,
};
