//! [`Network`]: a model between training steps with its optimizer state, the one place both
//! trainers keep, step, save and restore them.

use crate::checkpoint::{adam_from_bytes, module_from_bytes, module_to_bytes, optimizer_to_bytes};
use crate::TrainError;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Gradients;
use std::path::Path;

/// A model and its [`crate::FusedAdam`] state.
pub struct Network<M: Module> {
    /// Always present between calls; taken only while an optimizer step consumes it.
    model: Option<M>,
    optimizer: ModuleOptimizer,
}

impl<M: Module> Network<M> {
    /// `model` with a fresh optimizer.
    pub fn new(model: M) -> Self {
        Self { model: Some(model), optimizer: crate::fused_adam() }
    }

    /// The model.
    pub fn model(&self) -> &M {
        self.model.as_ref().expect("the model is present between steps")
    }

    /// One optimizer step on `grads` (the backward pass of a loss of [`Self::model`]).
    pub fn step(&mut self, learning_rate: f64, grads: Gradients) {
        let model = self.model.take().expect("the model is present between steps");
        let grads = GradientsParams::from_grads(grads, &model);
        self.model = Some(self.optimizer.step(learning_rate, model, grads));
    }

    /// The model's and the optimizer's burnpack bytes, for a checkpoint.
    pub fn to_bytes(&self) -> Result<(Vec<u8>, Vec<u8>), TrainError> {
        Ok((module_to_bytes(self.model())?, optimizer_to_bytes(&self.optimizer)?))
    }

    /// Restores both from a checkpoint's bytes (`path` names it in errors); on an error the
    /// network is left as it was.
    pub fn load(&mut self, model: &[u8], optimizer: &[u8], path: &Path) -> Result<(), TrainError> {
        let loaded = module_from_bytes(self.model().clone(), model, path)?;
        self.optimizer = adam_from_bytes(optimizer, path)?;
        self.model = Some(loaded);
        Ok(())
    }
}
