//! ReenactNet (Kim et al. 2021, Sec. 3.4): one shared encoder `E` and two decoders `D_s`, `D_t`,
//! trained to reconstruct renders of the source and the target rig,
//! `L_recon = |I_s − D_s(E(I_s))|₁ + |I_t − D_t(E(I_t))|₁`; at inference `Ī_t = D_t(E(I_s))`
//! translates a source render into the target rig's look.
//!
//! - [`ReenactNetConfig`]: image size, widths, latent. The default (64², encoder 3→32→64→128→256
//!   stride-2 4×4 convolutions with LeakyReLU 0.05, dense 4096→512; each decoder dense 512→4096
//!   and four stride-2 4×4 transposed convolutions 256→128→64→32→3 with a sigmoid) has
//!   8,370,086 trained parameters and costs 0.115 GFLOP per image (encoder + one decoder) at
//!   inference.
//! - [`ReenactNet`]: `encode`, `decode`, `reenact`; with `ReenactNetConfig::patch_size`, a patch
//!   branch (`decode_patch`) that draws each identity's region patch from the same shared code,
//!   trained by [`ReenactTrainer::with_patches`].
//! - [`ReenactTrainer`]: the training task for [`trainkit::train`] (checkpoints, resume, logs,
//!   sample strips `source | D_s(E(s)) | D_t(E(s)) | target | D_t(E(t)) | D_s(E(t))`).
//! - [`align`]: registers the source rig's renders onto the target's layout from where each
//!   rig's images vary (no correspondences), applied inside the network when
//!   `ReenactTrainConfig::align_source` is set.
//! - [`Reenactor`]: a trained network loaded from its checkpoint for inference.
//! - The layers are [`trainkit::layers`] (shared with BPNet): over 2× faster per training step
//!   than burn's `Conv2d` / `ConvTranspose2d` / `Linear` here.
//!
//! ```
//! use autoenc::{ReenactNet, ReenactNetConfig};
//! use burn::tensor::Tensor;
//! let config = ReenactNetConfig { image_size: 16, channels: vec![4, 8], latent: 8, leaky_slope: 0.05, source_alignment: None, patch_size: None };
//! let device = trainkit::cpu_device();
//! let net = ReenactNet::new(&config, 0, &device).unwrap();
//! let out = net.reenact(Tensor::zeros([2, 3, 16, 16], &device));
//! assert_eq!(out.dims(), [2, 3, 16, 16]);
//! ```

pub mod align;
mod model;
mod train;

pub use model::{Decoder, Encoder, Identity, ReenactNet, ReenactNetConfig};
pub use train::{reconstruction_loss, training_losses, ReenactTrainConfig, ReenactTrainer, Reenactor};
