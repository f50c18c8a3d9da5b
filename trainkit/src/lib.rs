//! Training services shared by the networks (`autoenc`'s ReenactNet and `bpnet`'s BPNet), so both
//! checkpoint, resume, log and stop the same way.
//!
//! - [`Trainable`] + [`train`]: the loop. A network implements one step, saving and loading of
//!   its state, and a sample image; the loop resumes from `checkpoint.ckpt`, writes checkpoints
//!   atomically every N steps and at the end, keeps `loss.csv` and `loss.png` in step with the
//!   checkpoint, draws sample strips, shows progress, stops cleanly on a flag and refuses to
//!   apply a step whose loss is NaN or infinite ([`TrainError::NonFinite`]).
//! - [`Checkpoint`]: one checksummed file holding metadata (network kind, configuration, step),
//!   the model record and the optimizer record (burnpack). A checkpoint of another configuration
//!   is a [`TrainError::Mismatch`] that names every differing setting.
//! - [`BatchOrder`]: seeded epoch shuffles; the batch of step `s` depends only on `(seed, s)`,
//!   which is what makes resume equal to an uninterrupted run.
//! - [`ImageSet`]: random access to RGB images streamed into `[B, 3, H, W]` tensors.
//! - [`FusedAdam`] / [`fused_adam`]: burn's Adam arithmetic in one pass per parameter (~3.5× less
//!   time in the optimizer on ReenactNet), with burn Adam's records.
//! - [`Network`]: a model between steps with its optimizer state (step, save, restore), as both
//!   trainers hold it.
//! - [`SeededInit`]: PyTorch-default initialisation from our own seeded generator;
//!   [`numbered_params`]: parameter ids in a fixed order, so one seed writes one checkpoint.
//! - [`plot`]: loss curves and bar charts as PNG, with a built-in pixel font.
//! - [`layers`]: both networks' layers (stride-2 4×4 convolutions and their transposes on NHWC
//!   maps, dense layers) as burn backend extensions with their own backward pass, one batched
//!   GEMM per product, bias and LeakyReLU fused; their parameters stay burn's modules.
//!
//! The backend is a runtime [`burn::tensor::Device`] (burn 0.22 dispatches on the device rather
//! than on a type parameter); [`cpu_device`] is the one we measured fastest on CPU.
//!
//! ```
//! use trainkit::BatchOrder;
//! let order = BatchOrder { len: 100, batch: 16, seed: 7 };
//! assert_eq!(order.batch(3), order.batch(3)); // a pure function of (seed, step)
//! assert_eq!(order.steps_per_epoch(), 7);
//! ```

mod adam;
mod checkpoint;
mod error;
mod images;
mod init;
pub mod layers;
mod log;
mod memory;
mod network;
mod order;
pub mod plot;
mod progress;
mod run;

pub use adam::{fused_adam, AdamCoefficients, FusedAdam, FusedAdamBackend};
pub use checkpoint::{
    adam_from_bytes, check_record_holds, module_from_bytes, module_to_bytes, optimizer_to_bytes, Checkpoint,
    CheckpointMeta, MAX_CHECKPOINT_BYTES,
};
pub use error::TrainError;
pub use images::{
    batch_tensor, mean_image, rgb_to_chw, tensor_to_rgb, upgrade_provenance, write_grid, write_labelled_grid,
    ImageSet, InMemoryImages, PngFolder,
};
pub use init::{numbered_params, SeededInit};
pub use log::LossLog;
pub use memory::{check_step_memory, memory_budget, strided_conv_activations, training_step_bytes};
pub use network::Network;
pub use order::BatchOrder;
pub use progress::{Progress, ProgressSink, Reporter};
pub use run::{check_finite, train, upgrade_train_config, LoopOptions, TrainSummary, Trainable};

/// The largest network either model builds (parameters), so a configuration read from a
/// checkpoint cannot ask for more memory than a machine has.
pub const MAX_NETWORK_PARAMETERS: f64 = (1u64 << 30) as f64;
/// The largest feature map of one image (values over channels and pixels) either model builds.
pub const MAX_FEATURE_VALUES: f64 = (1u64 << 28) as f64;
/// The largest image side either model takes.
pub const MAX_NETWORK_IMAGE_SIDE: usize = 4096;

/// Errors unless a network of `parameters` with feature maps of at most `feature_values` per image
/// at `image_size` is within [`MAX_NETWORK_PARAMETERS`], [`MAX_FEATURE_VALUES`] and
/// [`MAX_NETWORK_IMAGE_SIDE`] (figures in `f64`, so that no size can overflow on the way).
pub fn check_network_size(
    what: &str,
    image_size: usize,
    parameters: f64,
    feature_values: f64,
) -> Result<(), TrainError> {
    if image_size > MAX_NETWORK_IMAGE_SIDE
        || parameters > MAX_NETWORK_PARAMETERS
        || feature_values > MAX_FEATURE_VALUES
    {
        return Err(TrainError::Config(format!(
            "{what} at {image_size}² with {parameters:.3e} parameters and feature maps of {feature_values:.3e} values \
             is past the limits ({MAX_NETWORK_IMAGE_SIDE}² images, {MAX_NETWORK_PARAMETERS:.0e} parameters, \
             {MAX_FEATURE_VALUES:.0e} values per feature map)"
        )));
    }
    Ok(())
}

/// The largest training batch (images per step, per identity for ReenactNet): past it one
/// step's activations outgrow any machine this runs on.
pub const MAX_BATCH: usize = 1024;

/// Errors unless `batch` is in `1..=MAX_BATCH` and `learning_rate` is positive and finite.
pub fn check_batch_and_rate(batch: usize, learning_rate: f64) -> Result<(), TrainError> {
    if batch == 0 || batch > MAX_BATCH {
        return Err(TrainError::Config(format!("the batch must be 1 to {MAX_BATCH} images, got {batch}")));
    }
    if !(learning_rate.is_finite() && learning_rate > 0.0) {
        return Err(TrainError::Config(format!(
            "the learning rate must be positive and finite, got {learning_rate}"
        )));
    }
    Ok(())
}

/// burn's Flex backend (pure-Rust CPU, multi-threaded, SIMD): on our 2-core machine it ran the
/// ReenactNet step ~50× faster than the deprecated ndarray backend (see ARCHITECTURE.md).
pub fn cpu_device() -> burn::tensor::Device {
    burn::tensor::Device::flex()
}

/// For binaries whose global allocator is mimalloc: keep freed memory mapped instead of returning
/// it to the OS. A training step frees and re-allocates the same large buffers every step, and
/// with mimalloc's default (purge after 10 ms) each step paid for fresh pages again: the kernel's
/// page zeroing was 9.6% of a 128² ReenactNet step (perf), and this option took the step from
/// ~405 to ~367 ms (alternating runs). The resident size stays at its peak instead of shrinking.
///
/// Call it first thing in `main`, before other threads start (mimalloc's option API is not
/// thread safe). Libraries never call it; it changes nothing when mimalloc is not in use.
pub fn retain_freed_memory() {
    // mimalloc v3's `mi_option_purge_delay` (include/mimalloc.h: the 16th option); −1 = never
    // purge. Not exported by libmimalloc-sys ("not exposed as constants for stability").
    const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;
    // SAFETY: a plain option store, called before other threads run (see above).
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
}

/// [`cpu_device`] with autodiff, for training.
pub fn training_device() -> burn::tensor::Device {
    cpu_device().autodiff()
}
