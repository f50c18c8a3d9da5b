//! BPNet's rendering loss `L_r` through our rasterizer: evaluate the target rig at the predicted
//! weights, render with the sample's own rendering parameters, L1 against the sample's image,
//! raster backward, blendshape adjoint — per sample, on a per-thread renderer.
//!
//! - [`RasterRenderingLoss`]: the loss of one dataset's samples, as BPNet's trainer takes it.
//! - [`render_l1_and_gradient`] / [`render_loss_and_gradient`]: any image loss of a render and
//!   its gradient with respect to the weights.

use crate::dataset::Dataset;
use crate::error::fail;
use crate::view::RigView;
use crate::Result;
use blendshape::Rig;
use bpnet::RenderingLoss;
use raster::{Mesh, RenderParams, Renderer};
use std::cell::RefCell;
use trainkit::{ImageSet, TrainError};

thread_local! {
    pub(crate) static RENDERER: RefCell<Renderer> = RefCell::new(Renderer::new());
}

/// Renders through `view` with this thread's renderer (one per worker, reused).
pub(crate) fn render_in(view: &RigView, weights: &[f32], params: Option<&RenderParams>) -> Result<Vec<u8>> {
    RENDERER.with(|r| view.render(&mut r.borrow_mut(), weights, params))
}

/// BPNet's rendering loss through our rasterizer and the rig's adjoint.
pub struct RasterRenderingLoss<'a> {
    rig: &'a Rig,
    dataset: &'a Dataset,
    view: RigView<'a>,
}

impl<'a> RasterRenderingLoss<'a> {
    /// For samples of `dataset`, which must have been rendered from `rig`.
    pub fn new(rig: &'a Rig, dataset: &'a Dataset) -> Result<Self> {
        dataset.check_rig(rig)?;
        Ok(Self { rig, dataset, view: dataset.view().on(rig) })
    }

    fn sample_params(&self, sample: usize) -> Result<RenderParams, TrainError> {
        self.dataset.params(sample).map_err(|e| TrainError::Data(format!("{e:#}")))
    }

    /// `L_r = mean |I − R(V(w), p)|` over pixels and channels, and `dL_r/dw`.
    pub fn evaluate(&self, sample: usize, weights: &[f32]) -> Result<(f64, Vec<f32>), TrainError> {
        let params = self.sample_params(sample)?;
        let target = self.dataset.read_rgb(sample)?;
        render_l1_and_gradient(self.rig, &self.view, Some(&params), &target, weights)
            .map_err(|e| TrainError::Data(format!("rendering loss, sample {sample}: {e:#}")))
    }
}

/// `mean |I − R(V(w), p)|` over pixels and channels of `view`'s render of `rig` at `weights`
/// against the RGB bytes `image` (decoded by the view's encoding), and its gradient with respect
/// to the weights.
pub fn render_l1_and_gradient(
    rig: &Rig,
    view: &RigView,
    params: Option<&RenderParams>,
    image: &[u8],
    weights: &[f32],
) -> Result<(f64, Vec<f32>)> {
    let settings = view.settings();
    if image.len() != settings.width * settings.height * 3 {
        fail!(
            Mismatch,
            "the image has {} bytes, the view renders {}×{} RGB",
            image.len(),
            settings.width,
            settings.height
        );
    }
    let encoding = view.view().encoding;
    if !encoding.is_shaded() {
        fail!(Settings, "the rendering loss compares shaded renders; {} images are not", view.view());
    }
    render_loss_and_gradient(rig, view, params, weights, |color| {
        let n = (color.len() * 3) as f64;
        let mut loss = 0.0f64;
        let grad = color
            .iter()
            .enumerate()
            .map(|(p, c)| {
                let mut g = [0.0f32; 3];
                for ch in 0..3 {
                    let d = c[ch] - encoding.decode(image[p * 3 + ch]);
                    loss += d.abs() as f64;
                    g[ch] = (d.signum() * (d != 0.0) as i32 as f32) / n as f32;
                }
                glam::Vec3::from(g)
            })
            .collect();
        (loss / n, grad)
    })
}

/// An image loss of `view`'s render of `rig` at `weights` and its gradient with respect to the
/// weights: `loss` maps the render's linear colours (row major) to its value and its gradient
/// per pixel; the renderer's backward pass and the rig's adjoint carry that to the weights. Runs
/// on this thread's renderer.
pub fn render_loss_and_gradient(
    rig: &Rig,
    view: &RigView,
    params: Option<&RenderParams>,
    weights: &[f32],
    loss: impl FnOnce(&[glam::Vec3]) -> (f64, Vec<glam::Vec3>),
) -> Result<(f64, Vec<f32>)> {
    let scene = view.scene(params);
    let positions = rig.evaluate(weights)?;
    let mesh = Mesh::new(&positions, rig.triangles());
    RENDERER.with(|cell| {
        let mut renderer = cell.borrow_mut();
        let (frame, tape) = renderer.render_differentiable(&mesh, &scene, view.settings())?;
        let (value, grad_color) = loss(&frame.color);
        let grads = tape.backward(&mesh, &grad_color)?;
        renderer.recycle(tape);
        Ok((value, rig.adjoint(&grads.positions)?))
    })
}

impl RenderingLoss for RasterRenderingLoss<'_> {
    fn loss_and_gradient(&self, sample: usize, weights: &[f32]) -> Result<(f64, Vec<f32>), TrainError> {
        self.evaluate(sample, weights)
    }

    fn preview(&self, sample: usize, weights: &[f32]) -> Result<Option<Vec<u8>>, TrainError> {
        render_in(&self.view, weights, Some(&self.sample_params(sample)?))
            .map(Some)
            .map_err(|e| TrainError::Data(format!("{e:#}")))
    }
}
