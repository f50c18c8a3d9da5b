//! Training BPNet with `L_b = λ_w |w_t − w̄_t|₁ + λ_r |I_t − R(V_t(w̄_t), M_t, p_t)|₁`, the
//! rendering term's gradient supplied from outside the network.

use crate::model::{BpNet, BpNetConfig};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use trainkit::{
    batch_tensor, check_finite, module_from_bytes, BatchOrder, Checkpoint, ImageSet, LoopOptions, TrainError,
    TrainSummary, Trainable,
};

/// Images of the target rig with the weights that produced them.
pub trait LabelledImages: ImageSet {
    /// Weights per image (the rig's shape count).
    fn shape_count(&self) -> usize;
    /// The weights of image `index`.
    fn weights(&self, index: usize) -> Result<Vec<f32>, TrainError>;
}

/// The rendering loss `L_r` of one training sample and its gradient with respect to the predicted
/// weights. `bpnet` does not know how images are rendered: the pipeline supplies this (evaluate
/// the rig at the weights, render with the sample's own rendering parameters, L1 against the
/// sample's image, raster backward, blendshape adjoint).
pub trait RenderingLoss: Sync {
    /// `(L_r, dL_r/dw̄)` for dataset sample `sample` at predicted weights `weights`.
    fn loss_and_gradient(&self, sample: usize, weights: &[f32]) -> Result<(f64, Vec<f32>), TrainError>;

    /// A render of sample `sample`'s view at `weights` (RGB bytes at the network's image size),
    /// for sample strips; `None` if the provider cannot draw one.
    fn preview(&self, sample: usize, weights: &[f32]) -> Result<Option<Vec<u8>>, TrainError> {
        let _ = (sample, weights);
        Ok(None)
    }
}

/// Which loss terms train the network (the paper's Table 3 ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossMode {
    /// `L_w` only (supervised weights).
    Weights,
    /// `L_r` only (unsupervised, through the renderer).
    Render,
    /// `λ_w L_w + λ_r L_r`.
    Both,
}

impl LossMode {
    /// Whether the rendering loss is used.
    pub fn renders(self) -> bool {
        matches!(self, LossMode::Render | LossMode::Both)
    }

    /// All three, in the paper's table order.
    pub const ALL: [LossMode; 3] = [LossMode::Render, LossMode::Weights, LossMode::Both];

    /// `l_r`, `l_w`, `both`.
    pub fn name(self) -> &'static str {
        match self {
            LossMode::Weights => "l_w",
            LossMode::Render => "l_r",
            LossMode::Both => "both",
        }
    }
}

impl std::str::FromStr for WeightLoss {
    type Err = TrainError;
    /// `l1`, `l2`, `smooth-l1` (β = 0.05) or `smooth-l1:BETA`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        let bad = || {
            TrainError::Config(format!(
                "weight loss {s:?}: expected l1, l2, smooth-l1, smooth-l1:BETA, vertex or brow-vertex"
            ))
        };
        match s {
            "l1" => Ok(WeightLoss::L1),
            "l2" => Ok(WeightLoss::L2),
            "vertex" => Ok(WeightLoss::Vertex),
            "brow-vertex" => Ok(WeightLoss::BrowVertex),
            "smooth-l1" => Ok(WeightLoss::SmoothL1 { beta: 0.05 }),
            _ => match s.strip_prefix("smooth-l1:").map(str::parse::<f64>) {
                Some(Ok(beta)) if beta.is_finite() && beta > 0.0 => Ok(WeightLoss::SmoothL1 { beta }),
                _ => Err(bad()),
            },
        }
    }
}

impl std::str::FromStr for LossMode {
    type Err = TrainError;
    fn from_str(s: &str) -> Result<Self, TrainError> {
        match s {
            "l_w" | "weights" => Ok(LossMode::Weights),
            "l_r" | "render" => Ok(LossMode::Render),
            "both" => Ok(LossMode::Both),
            other => Err(TrainError::Config(format!("loss mode {other:?}: expected l_w, l_r or both"))),
        }
    }
}

/// The form of `L_w`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightLoss {
    /// `mean |w − w̄|`, the paper's.
    L1,
    /// Huber / smooth L1: quadratic below `beta`, `|r| − beta/2` above (PyTorch's
    /// `smooth_l1_loss` scaled to agree with L1 for large errors).
    ///
    /// Why it is our default: blendshape weights are sparse, so the per-shape median is 0 and
    /// plain L1 has a strong attractor in "predict 0 for everything" — every sample where a
    /// shape is off pushes its output down with the same force however close it is. In our test
    /// (a built-in rig at 32², 2,000 steps) L1 never left that solution (held-out jawOpen MAE
    /// 0.090 against 0.145 for the mean), smooth L1 with β = 0.05 learned it (0.010).
    SmoothL1 {
        /// Where the quadratic part ends.
        beta: f64,
    },
    /// `mean (w − w̄)²`.
    ///
    /// Why it exists: on dense poses of a real rig (ICT-FaceKit, 15 active shapes per pose,
    /// 64²) both L1 forms settle on "predict ~0" (held-out MAE 0.135 against 0.126 for zero and
    /// 0.192 for the mean), while the squared loss, whose attractor is the mean and whose pull
    /// grows with the error, learns (jawOpen held-out MAE 0.044 against 0.195 for the mean,
    /// PyTorch, same network, 6,000 steps).
    L2,
    /// `mean_b (r_b G r_bᵀ) / K`: the squared error of the vertices the residual `r` moves,
    /// where `G` is the rig's shape metric (`G_ij` the mean over vertices of shape `i`'s
    /// offsets dotted with shape `j`'s, scaled so its mean diagonal is 1: for orthonormal shapes
    /// this is [`WeightLoss::L2`]). Given by [`BpTrainer::with_shape_metric`].
    ///
    /// Why: what a user sees, and what we score, is the mesh. Under L2 a false 0.05 on a shape
    /// that moves the whole jaw costs what it costs on one that moves an eyelid a little.
    Vertex,
    /// [`WeightLoss::Vertex`] under a metric that also counts each brow's vertices as heavily
    /// as the whole mesh's (the caller's metric, [`BpTrainer::with_shape_metric`], as for
    /// `Vertex`).
    ///
    /// Why: a brow moves a few hundredths of what the jaw does, so under the mesh's metric a
    /// reader that leaves the brows still loses almost nothing, and learns to.
    BrowVertex,
}

const NO_SHAPE_METRIC: &str =
    "the vertex weight loss needs the rig's shape metric (BpTrainer::with_shape_metric)";

impl WeightLoss {
    /// Whether the loss is a form `r G rᵀ` that needs a shape metric.
    pub fn needs_metric(self) -> bool {
        matches!(self, WeightLoss::Vertex | WeightLoss::BrowVertex)
    }

    /// The mean loss of `predicted` against `truth` (`[B, K]`); `metric` is the `[K, K]` shape
    /// metric [`WeightLoss::Vertex`] needs (a configuration error without it).
    pub fn of(
        self,
        predicted: Tensor<2>,
        truth: Tensor<2>,
        metric: Option<&Tensor<2>>,
    ) -> Result<Tensor<1>, TrainError> {
        let residual = predicted - truth;
        Ok(match self {
            WeightLoss::L1 => residual.abs().mean(),
            WeightLoss::L2 => (residual.clone() * residual).mean(),
            WeightLoss::SmoothL1 { beta } => {
                let a = residual.abs();
                let m = a.clone().clamp_max(beta);
                (m.clone() * m.clone()).mul_scalar(0.5 / beta).add(a - m).mean()
            }
            WeightLoss::Vertex | WeightLoss::BrowVertex => {
                let Some(metric) = metric else {
                    return Err(TrainError::Config(NO_SHAPE_METRIC.into()));
                };
                let k = residual.dims()[1] as f64;
                (residual.clone().matmul(metric.clone()) * residual).sum_dim(1).mean().div_scalar(k)
            }
        })
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BpTrainConfig {
    /// The network.
    pub network: BpNetConfig,
    /// The target rig's shape names, in output order.
    pub shapes: Vec<String>,
    /// Loss terms.
    pub mode: LossMode,
    /// Form of `L_w`.
    pub weight_loss: WeightLoss,
    /// Weight of `L_w`.
    pub lambda_w: f64,
    /// Weight of `L_r`.
    pub lambda_r: f64,
    /// Images per step.
    pub batch: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Seed of the initial weights and the batch order.
    pub seed: u64,
    /// Logits beyond ±this are pulled back by a quadratic penalty (see [`logit_barrier`]).
    pub logit_bound: f64,
}

impl BpTrainConfig {
    /// The paper's settings (both terms, λ = 1, Adam 3e-4, batch 5) for a rig's shapes.
    pub fn new(shapes: Vec<String>) -> Self {
        Self {
            network: BpNetConfig::new(shapes.len()),
            shapes,
            mode: LossMode::Both,
            weight_loss: WeightLoss::SmoothL1 { beta: 0.05 },
            lambda_w: 1.0,
            lambda_r: 1.0,
            batch: 5,
            learning_rate: 3e-4,
            seed: 0,
            logit_bound: 6.0,
        }
    }

    /// Steps in `epochs` passes over `len` images.
    /// `None` when that many steps would not fit a `u64`.
    pub fn steps_for_epochs(&self, epochs: u64, len: usize) -> Option<u64> {
        epochs.checked_mul(len.div_ceil(self.batch.max(1)) as u64)
    }
}

/// The surrogate whose gradient with respect to `predicted` is exactly `gradient`:
/// `sum(w̄ ⊙ stop_grad(g))`. Its value is meaningless; only its gradient enters the step.
pub fn injected_loss(predicted: Tensor<2>, gradient: Tensor<2>) -> Tensor<1> {
    (predicted * gradient.detach()).sum()
}

/// The mean weights of (up to 512 evenly spaced) samples of `data`.
pub fn mean_weights(data: &dyn LabelledImages) -> Result<Vec<f32>, TrainError> {
    let n = data.len().clamp(1, 512);
    let mut sum = vec![0f64; data.shape_count()];
    for i in 0..n {
        for (acc, w) in sum.iter_mut().zip(data.weights(i * data.len() / n)?) {
            *acc += w as f64;
        }
    }
    Ok(sum.iter().map(|v| (v / n as f64) as f32).collect())
}

/// `mean(relu(|x| − bound)²)` over the head's logits.
///
/// Why: blendshape weights are sparse (most shapes are exactly 0 in most frames), so the L1 weight
/// loss pushes each sigmoid towards 0 on almost every sample, and Adam, which normalises the
/// vanishing gradient of a saturating sigmoid, keeps pushing the logits down at full speed: in
/// our tests every output collapsed to ~1e-38 (the median predictor) within a few hundred steps
/// and never recovered. Holding the logits within ±`bound` (σ(−6) = 0.0025) keeps the sigmoid's
/// gradient alive, and costs nothing for a network that predicts well.
pub fn logit_barrier(logits: Tensor<2>, bound: f64) -> Tensor<1> {
    let excess = burn::tensor::activation::relu(logits.abs().sub_scalar(bound));
    (excess.clone() * excess).mean()
}

/// The region patches a BPNet with a patch tower ([`BpNetConfig::patch_size`]) reads beside
/// its training images.
#[derive(Clone, Copy)]
pub struct Patches<'a> {
    /// Frame `i`'s patch with frame `i`'s weights (checked against the whole images' at the
    /// first, middle and last frame).
    pub images: &'a dyn LabelledImages,
    /// `L_r` on the patch (rendered through its crop camera), added to the whole image's;
    /// required when the mode renders.
    pub rendering: Option<&'a dyn RenderingLoss>,
}

/// BPNet with its optimizer and data, for [`trainkit::train`].
pub struct BpTrainer<'a> {
    config: BpTrainConfig,
    network: trainkit::Network<BpNet>,
    data: &'a dyn LabelledImages,
    rendering: Option<&'a dyn RenderingLoss>,
    patches: Option<Patches<'a>>,
    order: BatchOrder,
    /// The `[K, K]` shape metric of [`WeightLoss::Vertex`] and [`WeightLoss::BrowVertex`].
    metric: Option<Tensor<2>>,
    device: Device,
}

impl<'a> BpTrainer<'a> {
    /// A fresh network on `device` (autodiff) for `data`; `rendering` is required when the mode
    /// uses `L_r`.
    pub fn new(
        config: BpTrainConfig,
        data: &'a dyn LabelledImages,
        rendering: Option<&'a dyn RenderingLoss>,
        device: &Device,
    ) -> Result<Self, TrainError> {
        Self::build(config, data, rendering, None, device)
    }

    /// [`Self::new`] for a network with a patch tower, reading `patches` beside `data`.
    pub fn with_patches(
        config: BpTrainConfig,
        data: &'a dyn LabelledImages,
        rendering: Option<&'a dyn RenderingLoss>,
        patches: Patches<'a>,
        device: &Device,
    ) -> Result<Self, TrainError> {
        Self::build(config, data, rendering, Some(patches), device)
    }

    fn build(
        config: BpTrainConfig,
        data: &'a dyn LabelledImages,
        rendering: Option<&'a dyn RenderingLoss>,
        patches: Option<Patches<'a>>,
        device: &Device,
    ) -> Result<Self, TrainError> {
        if data.is_empty() {
            return Err(TrainError::Data("the BPNet training set is empty".into()));
        }
        if data.size() != config.network.image_size {
            return Err(TrainError::Data(format!(
                "the images are {}², the network takes {}²",
                data.size(),
                config.network.image_size
            )));
        }
        if data.shape_count() != config.network.outputs || config.shapes.len() != config.network.outputs {
            return Err(TrainError::Data(format!(
                "the data has {} weights per image, the network {} outputs and {} shape names",
                data.shape_count(),
                config.network.outputs,
                config.shapes.len()
            )));
        }
        if config.mode.renders() && rendering.is_none() {
            return Err(TrainError::Config(format!(
                "loss mode {} needs a rendering loss",
                config.mode.name()
            )));
        }
        check_patches(&config, data, patches.as_ref())?;
        trainkit::check_batch_and_rate(config.batch, config.learning_rate)?;
        config.network.validate()?;
        trainkit::check_step_memory("BPNet", config.network.training_step_bytes(config.batch))?;
        for (name, lambda) in [("lambda_w", config.lambda_w), ("lambda_r", config.lambda_r)] {
            if !(lambda.is_finite() && lambda >= 0.0) {
                return Err(TrainError::Config(format!("{name} must be finite and ≥ 0, got {lambda}")));
            }
        }
        let model = BpNet::new(&config.network, config.seed, device)?
            .with_input_mean(trainkit::mean_image(data, device)?)
            .with_output_prior(&mean_weights(data)?);
        let model = match &patches {
            Some(p) => model.with_patch_mean(trainkit::mean_image(p.images, device)?),
            None => model,
        };
        let model = trainkit::numbered_params(model);
        let order = BatchOrder { len: data.len(), batch: config.batch, seed: config.seed ^ 0xb9 };
        Ok(Self {
            config,
            network: trainkit::Network::new(model),
            data,
            rendering,
            patches,
            order,
            metric: None,
            device: device.clone(),
        })
    }

    /// Gives [`WeightLoss::Vertex`] its shape metric: `K × K` values, row-major, symmetric,
    /// finite, with a positive diagonal.
    pub fn with_shape_metric(mut self, metric: &[f32]) -> Result<Self, TrainError> {
        let k = self.config.network.outputs;
        if metric.len() != k * k {
            return Err(TrainError::Config(format!(
                "the shape metric has {} values, {k} shapes need {}",
                metric.len(),
                k * k
            )));
        }
        let at = |i: usize, j: usize| metric[i * k + j];
        let symmetric =
            (0..k).all(|i| (0..k).all(|j| (at(i, j) - at(j, i)).abs() <= 1e-5 * at(i, i).abs().max(1.0)));
        if !(metric.iter().all(|v| v.is_finite()) && symmetric && (0..k).all(|i| at(i, i) > 0.0)) {
            return Err(TrainError::Config(
                "the shape metric must be finite and symmetric with a positive diagonal".into(),
            ));
        }
        self.metric = Some(Tensor::from_data(TensorData::new(metric.to_vec(), [k, k]), &self.device));
        Ok(self)
    }

    /// How it trains.
    pub fn train_config(&self) -> &BpTrainConfig {
        &self.config
    }

    /// The network being trained.
    pub fn model(&self) -> &BpNet {
        self.network.model()
    }

    /// Trains with `options` (see [`trainkit::train`]).
    pub fn run(&mut self, options: &LoopOptions) -> Result<TrainSummary, TrainError> {
        if self.config.weight_loss.needs_metric() && self.metric.is_none() {
            return Err(TrainError::Config(NO_SHAPE_METRIC.into()));
        }
        trainkit::train(self, options)
    }

    fn weights_tensor(&self, indices: &[usize]) -> Result<Tensor<2>, TrainError> {
        let k = self.config.network.outputs;
        let mut values = Vec::with_capacity(indices.len() * k);
        for &i in indices {
            let w = self.data.weights(i)?;
            if w.len() != k {
                return Err(TrainError::Data(format!("sample {i} has {} weights, expected {k}", w.len())));
            }
            values.extend(w);
        }
        Ok(Tensor::from_data(TensorData::new(values, [indices.len(), k]), &self.device))
    }

    /// The batch's patches, for a network with a patch tower.
    fn patch_batch(&self, indices: &[usize], device: &Device) -> Result<Option<Tensor<4>>, TrainError> {
        self.patches.map(|p| batch_tensor(p.images, indices, device)).transpose()
    }

    /// Mean `L_r` over the batch and `λ_r/B · dL_r/dw̄` per sample, rendered in parallel (with
    /// patches: the whole image's term plus the patch's).
    fn rendering_term(&self, indices: &[usize], predicted: &[f32]) -> Result<(f64, Vec<f32>), TrainError> {
        let whole = self.rendering.expect("checked at construction");
        let patch = self.patches.and_then(|p| p.rendering);
        let k = self.config.network.outputs;
        let results: Vec<(f64, Vec<f32>)> = indices
            .par_iter()
            .enumerate()
            .map(|(b, &i)| {
                let w = &predicted[b * k..(b + 1) * k];
                let (mut loss, mut gradient) = whole.loss_and_gradient(i, w)?;
                if let Some(patch) = patch {
                    let (l, g) = patch.loss_and_gradient(i, w)?;
                    if g.len() != gradient.len() {
                        return Err(TrainError::Data(format!(
                            "the patch's rendering loss returned {} gradients for {k} weights",
                            g.len()
                        )));
                    }
                    loss += l;
                    gradient.iter_mut().zip(g).for_each(|(a, b)| *a += b);
                }
                Ok((loss, gradient))
            })
            .collect::<Result<_, _>>()?;
        let n = indices.len() as f64;
        let scale = (self.config.lambda_r / n) as f32;
        let mut gradient = Vec::with_capacity(indices.len() * k);
        for (_, g) in &results {
            if g.len() != k {
                return Err(TrainError::Data(format!(
                    "the rendering loss returned {} gradients for {k} weights",
                    g.len()
                )));
            }
            gradient.extend(g.iter().map(|v| v * scale));
        }
        Ok((results.iter().map(|r| r.0).sum::<f64>() / n, gradient))
    }
}

impl Trainable for BpTrainer<'_> {
    fn kind(&self) -> &'static str {
        "bpnet"
    }

    fn config(&self) -> serde_json::Value {
        let mut config = serde_json::json!({
            "train": self.config,
            "images": self.data.len(),
            "rig": self.data.provenance(),
            "view": self.data.view(),
        });
        if let Some(p) = &self.patches {
            config["patch_view"] = serde_json::json!(p.images.view());
        }
        config
    }

    fn loss_names(&self) -> Vec<String> {
        vec!["total".into(), "l_w".into(), "l_r".into()]
    }

    fn images_per_step(&self) -> usize {
        self.config.batch
    }

    fn upgrade_config(&self, stored: serde_json::Value) -> serde_json::Value {
        let stored = trainkit::upgrade_train_config::<BpTrainConfig>(stored);
        trainkit::upgrade_provenance(stored, &self.config(), &["rig", "view", "patch_view"])
    }

    fn train_step(&mut self, step: u64) -> Result<Vec<f64>, TrainError> {
        let indices = self.order.batch(step);
        let images = batch_tensor(self.data, &indices, &self.device)?;
        let patches = self.patch_batch(&indices, &self.device)?;
        let truth = self.weights_tensor(&indices)?;
        let logits = self.network.model().forward_logits(images, patches);
        let barrier = logit_barrier(logits.clone(), self.config.logit_bound);
        let predicted = burn::tensor::activation::sigmoid(logits);
        let l_w = self.config.weight_loss.of(predicted.clone(), truth, self.metric.as_ref())?;
        let mut objective = None;
        let mut l_r = f64::NAN;
        if self.config.mode.renders() {
            let values: Vec<f32> =
                predicted.clone().into_data().convert::<f32>().try_into_vec::<f32>().expect("float tensor");
            let (loss, gradient) = self.rendering_term(&indices, &values)?;
            l_r = loss;
            let g = Tensor::from_data(
                TensorData::new(gradient, [indices.len(), self.config.network.outputs]),
                &self.device,
            );
            objective = Some(injected_loss(predicted, g));
        }
        let l_w_value = l_w.clone().into_scalar::<f32>() as f64;
        let objective = match (self.config.mode, objective) {
            (LossMode::Weights, _) => l_w.mul_scalar(self.config.lambda_w),
            (LossMode::Render, Some(o)) => o,
            (LossMode::Both, Some(o)) => l_w.mul_scalar(self.config.lambda_w) + o,
            _ => unreachable!("rendering modes always build the surrogate"),
        } + barrier;
        let total = match self.config.mode {
            LossMode::Weights => self.config.lambda_w * l_w_value,
            LossMode::Render => self.config.lambda_r * l_r,
            LossMode::Both => self.config.lambda_w * l_w_value + self.config.lambda_r * l_r,
        };
        // `l_r` is not computed in the weights-only mode; log 0 there rather than NaN.
        let values = vec![total, l_w_value, if l_r.is_nan() { 0.0 } else { l_r }];
        check_finite(step, &self.loss_names(), &values)?;
        self.network.step(self.config.learning_rate, objective.backward());
        Ok(values)
    }

    fn save_state(&self) -> Result<(Vec<u8>, Vec<u8>), TrainError> {
        self.network.to_bytes()
    }

    fn load_state(&mut self, model: &[u8], optimizer: &[u8], path: &Path) -> Result<(), TrainError> {
        self.network.load(model, optimizer, path)
    }

    fn write_samples(&mut self, _step: u64, path: &Path) -> Result<(), TrainError> {
        let n = 4.min(self.data.len());
        let indices: Vec<usize> = (0..n).collect();
        let net = self.model().valid();
        let cpu = trainkit::cpu_device();
        let predicted =
            net.forward(batch_tensor(self.data, &indices, &cpu)?, self.patch_batch(&indices, &cpu)?);
        let k = self.config.network.outputs;
        let values: Vec<f32> =
            predicted.into_data().convert::<f32>().try_into_vec::<f32>().expect("float tensor");
        // A grid's cells are one size: patches of another side are left out of it.
        let patch_in_grid = self
            .patches
            .filter(|p| p.images.size() == self.config.network.image_size)
            .and_then(|p| p.rendering.map(|r| (p.images, r)));
        if let Some(provider) = self.rendering {
            // One row per sample: input | render at the predicted weights (| patch | its render).
            let mut rows = Vec::new();
            for (b, &i) in indices.iter().enumerate() {
                let w = &values[b * k..(b + 1) * k];
                let mut row = vec![self.data.read_rgb(i)?];
                if let Some(img) = provider.preview(i, w)? {
                    row.push(img);
                }
                if let Some((patches, render)) = patch_in_grid {
                    row.push(patches.read_rgb(i)?);
                    if let Some(img) = render.preview(i, w)? {
                        row.push(img);
                    }
                }
                rows.push(row);
            }
            return trainkit::write_grid(&rows, self.config.network.image_size, path);
        }
        // Without a renderer: true vs predicted weights of the first sample.
        let truth = self.data.weights(0)?;
        let rows: Vec<(String, Vec<f64>)> = self
            .config
            .shapes
            .iter()
            .enumerate()
            .map(|(j, name)| (name.clone(), vec![truth[j] as f64, values[j] as f64]))
            .collect();
        trainkit::plot::bar_chart("sample 0 weights", &["true", "predicted"], &rows, path)
    }
}

/// Errors unless `patches` is there exactly when the network has a patch tower, of its side,
/// frame for frame `data`'s, with a rendering loss when the mode renders.
fn check_patches(
    config: &BpTrainConfig,
    data: &dyn LabelledImages,
    patches: Option<&Patches>,
) -> Result<(), TrainError> {
    let p = match (config.network.patch_size, patches) {
        (None, None) => return Ok(()),
        (Some(side), Some(p)) => {
            if p.images.size() != side {
                return Err(TrainError::Data(format!(
                    "the patches are {}², the network's patch tower takes {side}²",
                    p.images.size()
                )));
            }
            p
        }
        (Some(side), None) => {
            return Err(TrainError::Config(format!("the network reads {side}² patches and none were given")))
        }
        (None, Some(_)) => {
            return Err(TrainError::Config("patches were given to a network without a patch tower".into()))
        }
    };
    if p.images.len() != data.len() || p.images.shape_count() != data.shape_count() {
        return Err(TrainError::Data(format!(
            "{} patches with {} weights each for {} images with {}: the patches must be the images' frames",
            p.images.len(),
            p.images.shape_count(),
            data.len(),
            data.shape_count()
        )));
    }
    let last = data.len() - 1;
    for i in [0, last / 2, last] {
        if p.images.weights(i)? != data.weights(i)? {
            return Err(TrainError::Data(format!(
                "patch {i}'s weights are not image {i}'s: the patches must be the images' frames"
            )));
        }
    }
    if config.mode.renders() && p.rendering.is_none() {
        return Err(TrainError::Config(format!(
            "loss mode {} needs a rendering loss for the patches too",
            config.mode.name()
        )));
    }
    Ok(())
}

/// A trained BPNet loaded for inference.
#[derive(Debug)]
pub struct WeightPredictor {
    /// The network (no autodiff).
    pub net: BpNet,
    /// How it was trained (shape names included).
    pub config: BpTrainConfig,
    /// Provenance of its training images, when recorded.
    trained_on: Option<String>,
    /// The view they were rendered in, when recorded.
    trained_view: Option<String>,
    /// The view of the patches it read beside them (networks with a patch tower).
    trained_patch_view: Option<String>,
    device: Device,
}

impl WeightPredictor {
    /// Loads `checkpoint` on `device`.
    pub fn load(checkpoint: &Path, device: &Device) -> Result<Self, TrainError> {
        let (ckpt, config): (Checkpoint, BpTrainConfig) = Checkpoint::read_trained(checkpoint, "bpnet")?;
        config.network.validate()?;
        trainkit::check_record_holds(
            "BPNet",
            config.network.parameter_count(),
            ckpt.model.len(),
            checkpoint,
        )?;
        let net =
            module_from_bytes(BpNet::new(&config.network, config.seed, device)?, &ckpt.model, checkpoint)?;
        let recorded = |key: &str| ckpt.meta.config.get(key).and_then(|v| v.as_str()).map(str::to_string);
        let (trained_on, trained_view) = (recorded("rig"), recorded("view"));
        let trained_patch_view = recorded("patch_view");
        Ok(Self { net, config, trained_on, trained_view, trained_patch_view, device: device.clone() })
    }

    /// The [`trainkit::ImageSet::view`] of the patches a network with a patch tower was
    /// trained on (`None` without one).
    pub fn trained_patch_view(&self) -> Option<&str> {
        self.trained_patch_view.as_deref()
    }

    /// The form of `L_w` it was trained with.
    pub fn weight_loss(&self) -> WeightLoss {
        self.config.weight_loss
    }

    /// The side of the patches it reads beside each image (`None`: the image only).
    pub fn patch_size(&self) -> Option<usize> {
        self.config.network.patch_size
    }

    /// The [`trainkit::ImageSet::provenance`] of its training images, as the checkpoint recorded
    /// it (`None` for checkpoints from before it was recorded).
    pub fn trained_on(&self) -> Option<&str> {
        self.trained_on.as_deref()
    }

    /// The [`trainkit::ImageSet::view`] of its training images, as recorded (`None` for
    /// checkpoints from before views were recorded).
    pub fn trained_view(&self) -> Option<&str> {
        self.trained_view.as_deref()
    }

    /// Errors unless the network predicts exactly `shapes` (the rig it is used with), naming the
    /// first difference.
    pub fn check_shapes<'s>(
        &self,
        shapes: impl IntoIterator<Item = &'s str>,
        checkpoint: &Path,
    ) -> Result<(), TrainError> {
        let shapes: Vec<&str> = shapes.into_iter().collect();
        let mismatch =
            |differences: String| TrainError::Mismatch { path: checkpoint.to_path_buf(), differences };
        if shapes.len() != self.config.shapes.len() {
            return Err(mismatch(format!(
                "the network predicts {} weights, the rig has {} shapes",
                self.config.shapes.len(),
                shapes.len()
            )));
        }
        if let Some(i) = (0..shapes.len()).find(|&i| shapes[i] != self.config.shapes[i]) {
            return Err(mismatch(format!(
                "output {i} is {:?}, the rig's shape {i} is {:?}",
                self.config.shapes[i], shapes[i]
            )));
        }
        Ok(())
    }

    /// The image side the network takes.
    pub fn image_size(&self) -> usize {
        self.config.network.image_size
    }

    /// Predicts weights for interleaved RGB byte images (and, for a network with a patch tower,
    /// the same frames' patches; an error if they are given to the wrong kind of network).
    pub fn predict_rgb(
        &self,
        images: &[Vec<u8>],
        patches: Option<&[Vec<u8>]>,
    ) -> Result<Vec<Vec<f32>>, TrainError> {
        let set = trainkit::InMemoryImages::new(self.image_size(), images.to_vec())?;
        let patches = match (patches, self.patch_size()) {
            (Some(p), Some(side)) if p.len() == images.len() => {
                Some(trainkit::InMemoryImages::new(side, p.to_vec())?)
            }
            (None, None) => None,
            (p, side) => return Err(wrong_patches(p.map(<[_]>::len), images.len(), side)),
        };
        let indices: Vec<usize> = (0..images.len()).collect();
        let batch = batch_tensor(&set, &indices, &self.device)?;
        let patches = patches.map(|p| batch_tensor(&p, &indices, &self.device)).transpose()?;
        self.predict(batch, patches)
    }

    /// Predicts weights for a `[B, 3, S, S]` batch (with a patch tower, and its `[B, 3, P, P]`
    /// patches).
    pub fn predict(
        &self,
        images: Tensor<4>,
        patches: Option<Tensor<4>>,
    ) -> Result<Vec<Vec<f32>>, TrainError> {
        let [b, ..] = images.dims();
        match (&patches, self.patch_size()) {
            (Some(p), Some(side)) if p.dims() == [b, 3, side, side] => {}
            (None, None) => {}
            (p, side) => return Err(wrong_patches(p.as_ref().map(|p| p.dims()[0]), b, side)),
        }
        let k = self.config.network.outputs;
        let values: Vec<f32> = self
            .net
            .forward(images, patches)
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("float tensor");
        Ok(values.chunks(k).map(<[f32]>::to_vec).collect())
    }
}

/// The error for patches that do not fit the network: given to one without a patch tower,
/// missing for one with it, or not one per image.
fn wrong_patches(given: Option<usize>, images: usize, side: Option<usize>) -> TrainError {
    TrainError::Data(match (given, side) {
        (Some(n), None) => format!("{n} patches given to a BPNet that reads images only"),
        (None, Some(side)) => {
            format!("this BPNet reads a {side}² patch beside each image, and none were given")
        }
        (Some(n), Some(side)) => {
            format!("{n} patches for {images} images (the BPNet reads one {side}² patch per image)")
        }
        (None, None) => unreachable!("no patches for a network without a patch tower is right"),
    })
}

/// A predictor's weight error on held-out labelled images, beside the two constant predictors
/// a collapsed network matches: the training set's mean pose and the neutral (all zero).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldOut {
    /// Images scored.
    pub images: usize,
    /// Mean absolute weight error of the network.
    pub mae: f64,
    /// The same of the training set's mean pose.
    pub mean_mae: f64,
    /// The same of the neutral (every weight 0).
    pub zero_mae: f64,
    /// Per shape `(name, network, mean pose, zero)`, in output order.
    pub per_shape: Vec<(String, f64, f64, f64)>,
}

impl HeldOut {
    /// Shapes whose error the network cuts to at most `fraction` of the better constant's.
    pub fn shapes_learned(&self, fraction: f64) -> usize {
        self.per_shape.iter().filter(|(_, net, mean, zero)| *net <= fraction * mean.min(*zero)).count()
    }
}

/// Scores `predictor` on every image of `test` (in batches of 64; with a patch tower, beside
/// `patches`, the same frames' patches) against `train_mean`, the training set's mean weights
/// (see [`mean_weights`]).
pub fn held_out(
    predictor: &WeightPredictor,
    test: &dyn LabelledImages,
    patches: Option<&dyn ImageSet>,
    train_mean: &[f32],
) -> Result<HeldOut, TrainError> {
    let k = predictor.config.network.outputs;
    if test.shape_count() != k || train_mean.len() != k {
        return Err(TrainError::Data(format!(
            "the test set has {} weights per image, the mean {}, the network {k} outputs",
            test.shape_count(),
            train_mean.len()
        )));
    }
    if test.size() != predictor.image_size() {
        return Err(TrainError::Data(format!(
            "the test images are {}², the network takes {}²",
            test.size(),
            predictor.image_size()
        )));
    }
    if let Some(p) = patches.filter(|p| p.len() != test.len()) {
        return Err(wrong_patches(Some(p.len()), test.len(), predictor.patch_size()));
    }
    let mut sums = vec![[0f64; 3]; k];
    for start in (0..test.len()).step_by(64) {
        let indices: Vec<usize> = (start..(start + 64).min(test.len())).collect();
        let patches = patches.map(|p| batch_tensor(p, &indices, &predictor.device)).transpose()?;
        let predicted = predictor.predict(batch_tensor(test, &indices, &predictor.device)?, patches)?;
        for (&i, p) in indices.iter().zip(&predicted) {
            let truth = test.weights(i)?;
            for j in 0..k {
                let t = truth[j] as f64;
                sums[j][0] += (p[j] as f64 - t).abs();
                sums[j][1] += (train_mean[j] as f64 - t).abs();
                sums[j][2] += t.abs();
            }
        }
    }
    let n = test.len().max(1) as f64;
    let per_shape: Vec<(String, f64, f64, f64)> = predictor
        .config
        .shapes
        .iter()
        .zip(&sums)
        .map(|(name, s)| (name.clone(), s[0] / n, s[1] / n, s[2] / n))
        .collect();
    let average = |f: fn(&(String, f64, f64, f64)) -> f64| per_shape.iter().map(f).sum::<f64>() / k as f64;
    Ok(HeldOut {
        images: test.len(),
        mae: average(|s| s.1),
        mean_mae: average(|s| s.2),
        zero_mae: average(|s| s.3),
        per_shape,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_losses_parse_and_agree_with_their_formulas() {
        assert_eq!("l1".parse::<WeightLoss>().unwrap(), WeightLoss::L1);
        assert_eq!("l2".parse::<WeightLoss>().unwrap(), WeightLoss::L2);
        assert_eq!("smooth-l1".parse::<WeightLoss>().unwrap(), WeightLoss::SmoothL1 { beta: 0.05 });
        assert_eq!("smooth-l1:0.2".parse::<WeightLoss>().unwrap(), WeightLoss::SmoothL1 { beta: 0.2 });
        for bad in ["l3", "smooth-l1:", "smooth-l1:-1", "smooth-l1:nan"] {
            assert!(bad.parse::<WeightLoss>().is_err(), "{bad}");
        }
        let device = trainkit::cpu_device();
        let r = [0.5f32, -0.02, 0.1, -1.0];
        let residual = Tensor::<2>::from_data(TensorData::new(r.to_vec(), [2, 2]), &device);
        let value = |loss: WeightLoss| {
            loss.of(residual.clone(), residual.zeros_like(), None).unwrap().into_scalar::<f32>() as f64
        };
        let mean = |f: &dyn Fn(f64) -> f64| r.iter().map(|&x| f(x as f64)).sum::<f64>() / 4.0;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(close(value(WeightLoss::L1), mean(&|x| x.abs())));
        assert!(close(value(WeightLoss::L2), mean(&|x| x * x)));
        let huber = |x: f64| if x.abs() < 0.2 { 0.5 * x * x / 0.2 } else { x.abs() - 0.1 };
        assert!(close(value(WeightLoss::SmoothL1 { beta: 0.2 }), mean(&huber)));
    }

    #[test]
    fn the_vertex_loss_is_its_formula() {
        assert_eq!("vertex".parse::<WeightLoss>().unwrap(), WeightLoss::Vertex);
        let device = trainkit::cpu_device();
        let tensor = |v: &[f32], shape: [usize; 2]| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), shape), &device)
        };
        let (p, t) = ([0.6f32, 0.02, 0.3, 0.9], [0.5f32, 0.0, 0.4, 1.0]);
        let (predicted, truth) = (tensor(&p, [2, 2]), tensor(&t, [2, 2]));
        // Two shapes that overlap: G = [[2, 0.5], [0.5, 1]].
        let g = [2.0f32, 0.5, 0.5, 1.0];
        let vertex = WeightLoss::Vertex
            .of(predicted.clone(), truth.clone(), Some(&tensor(&g, [2, 2])))
            .unwrap()
            .into_scalar::<f32>() as f64;
        let naive: f64 = (0..2)
            .map(|b| {
                let r = [(p[2 * b] - t[2 * b]) as f64, (p[2 * b + 1] - t[2 * b + 1]) as f64];
                (r[0] * r[0] * 2.0 + 2.0 * r[0] * r[1] * 0.5 + r[1] * r[1]) / 2.0
            })
            .sum::<f64>()
            / 2.0;
        assert!((vertex - naive).abs() < 1e-7, "{vertex} vs {naive}");
        // With the identity metric it is L2.
        let identity = WeightLoss::Vertex
            .of(predicted.clone(), truth.clone(), Some(&tensor(&[1.0, 0.0, 0.0, 1.0], [2, 2])))
            .unwrap()
            .into_scalar::<f32>();
        let l2 = WeightLoss::L2.of(predicted.clone(), truth.clone(), None).unwrap().into_scalar::<f32>();
        assert!(WeightLoss::Vertex.of(predicted, truth, None).is_err(), "no metric, no vertex loss");
        assert!((identity - l2).abs() < 1e-7, "{identity} vs {l2}");
    }
}
