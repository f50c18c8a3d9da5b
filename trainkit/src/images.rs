//! Image sets streamed into batches, and conversions between tensors and RGB bytes.

use crate::TrainError;
use burn::tensor::{Device, Tensor, TensorData};
use std::path::{Path, PathBuf};

/// Random access to equally sized RGB images; records are read on demand, so a set can be larger
/// than memory.
pub trait ImageSet: Sync {
    /// Number of images.
    fn len(&self) -> usize;
    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Side length in pixels (images are square).
    fn size(&self) -> usize;
    /// Image `index` as interleaved RGB bytes, row 0 at the top.
    fn read_rgb(&self, index: usize) -> Result<Vec<u8>, TrainError>;
    /// What the images were made from (a rendered dataset's rig name and hash), recorded in the
    /// checkpoints of networks trained on them so they are not used with another rig's images.
    /// `None` when unknown (in-memory sets).
    fn provenance(&self) -> Option<String> {
        None
    }
    /// The view the images were rendered in (side, shadows, framing: what a renderer must match
    /// to make images the network was trained on), recorded in checkpoints beside
    /// [`ImageSet::provenance`]. `None` when unknown.
    fn view(&self) -> Option<String> {
        None
    }
}

/// Fills the provenance keys `keys` of a stored checkpoint configuration that predates them
/// with this run's values (such a checkpoint cannot be checked; it resumes as before), leaving
/// recorded ones alone so that a different rig is refused.
pub fn upgrade_provenance(
    mut stored: serde_json::Value,
    current: &serde_json::Value,
    keys: &[&str],
) -> serde_json::Value {
    if let (Some(stored), Some(current)) = (stored.as_object_mut(), current.as_object()) {
        for &key in keys {
            if let (None, Some(value)) = (stored.get(key), current.get(key)) {
                stored.insert(key.to_string(), value.clone());
            }
        }
    }
    stored
}

/// Images held in memory (tests, small sets, single frames at inference).
#[derive(Debug, Clone)]
pub struct InMemoryImages {
    size: usize,
    images: Vec<Vec<u8>>,
}

impl InMemoryImages {
    /// Errors unless every image is `size × size × 3` bytes.
    pub fn new(size: usize, images: Vec<Vec<u8>>) -> Result<Self, TrainError> {
        if let Some(i) = images.iter().position(|im| im.len() != size * size * 3) {
            return Err(TrainError::Data(format!(
                "image {i} has {} bytes, a {size}×{size} RGB image has {}",
                images[i].len(),
                size * size * 3
            )));
        }
        Ok(Self { size, images })
    }
}

impl ImageSet for InMemoryImages {
    fn len(&self) -> usize {
        self.images.len()
    }
    fn size(&self) -> usize {
        self.size
    }
    fn read_rgb(&self, index: usize) -> Result<Vec<u8>, TrainError> {
        self.images.get(index).cloned().ok_or_else(|| TrainError::Data(format!("no image {index}")))
    }
}

/// A folder of square PNG files of one size, in file-name order.
#[derive(Debug, Clone)]
pub struct PngFolder {
    size: usize,
    files: Vec<PathBuf>,
}

impl PngFolder {
    /// Lists `dir/*.png` and checks the first one's size (every read checks its own).
    pub fn open(dir: &Path) -> Result<Self, TrainError> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(TrainError::io(dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
            .collect();
        files.sort();
        let first =
            files.first().ok_or_else(|| TrainError::Data(format!("{}: no PNG files", dir.display())))?;
        let (w, h) = image::image_dimensions(first)
            .map_err(|e| TrainError::Data(format!("{}: {e}", first.display())))?;
        if w != h {
            return Err(TrainError::Data(format!("{}: {w}×{h} is not square", first.display())));
        }
        Ok(Self { size: w as usize, files })
    }
}

impl ImageSet for PngFolder {
    fn len(&self) -> usize {
        self.files.len()
    }
    fn size(&self) -> usize {
        self.size
    }
    fn read_rgb(&self, index: usize) -> Result<Vec<u8>, TrainError> {
        let path = &self.files[index];
        let img =
            image::open(path).map_err(|e| TrainError::Data(format!("{}: {e}", path.display())))?.to_rgb8();
        if img.width() as usize != self.size || img.height() as usize != self.size {
            return Err(TrainError::Data(format!(
                "{}: {}×{}, the folder's images are {}²",
                path.display(),
                img.width(),
                img.height(),
                self.size
            )));
        }
        Ok(img.into_raw())
    }
}

/// The mean of (up to 512 evenly spaced) images of `data`, `[3, S, S]`.
pub fn mean_image(data: &dyn ImageSet, device: &Device) -> Result<Tensor<3>, TrainError> {
    let s = data.size();
    let n = data.len().min(512);
    let mut sum = vec![0f64; 3 * s * s];
    let mut chw = vec![0f32; 3 * s * s];
    for i in 0..n {
        rgb_to_chw(&data.read_rgb(i * data.len() / n)?, s, &mut chw);
        for (acc, v) in sum.iter_mut().zip(&chw) {
            *acc += *v as f64;
        }
    }
    let mean: Vec<f32> = sum.iter().map(|v| (v / n.max(1) as f64) as f32).collect();
    Ok(Tensor::from_data(TensorData::new(mean, [3, s, s]), device))
}

/// Reads `indices` from `set` into a `[batch, 3, size, size]` tensor with values in [0, 1].
pub fn batch_tensor(set: &dyn ImageSet, indices: &[usize], device: &Device) -> Result<Tensor<4>, TrainError> {
    let s = set.size();
    let mut values = vec![0f32; indices.len() * 3 * s * s];
    for (b, &i) in indices.iter().enumerate() {
        let rgb = set.read_rgb(i)?;
        if rgb.len() != s * s * 3 {
            return Err(TrainError::Data(format!(
                "image {i} has {} bytes, expected {}",
                rgb.len(),
                s * s * 3
            )));
        }
        rgb_to_chw(&rgb, s, &mut values[b * 3 * s * s..(b + 1) * 3 * s * s]);
    }
    Ok(Tensor::from_data(TensorData::new(values, [indices.len(), 3, s, s]), device))
}

/// Interleaved RGB bytes → planar floats in [0, 1].
pub fn rgb_to_chw(rgb: &[u8], size: usize, out: &mut [f32]) {
    let plane = size * size;
    for (p, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * plane + p] = px[c] as f32 / 255.0;
        }
    }
}

/// A `[batch, 3, H, W]` tensor → one interleaved RGB byte image per batch item.
pub fn tensor_to_rgb(images: Tensor<4>) -> Vec<Vec<u8>> {
    let [b, c, h, w] = images.dims();
    let values: Vec<f32> = images.into_data().convert::<f32>().try_into_vec::<f32>().expect("float tensor");
    (0..b)
        .map(|i| {
            let mut rgb = vec![0u8; h * w * 3];
            for p in 0..h * w {
                for ch in 0..3 {
                    let v = values[(i * c + ch.min(c - 1)) * h * w + p];
                    rgb[p * 3 + ch] = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                }
            }
            rgb
        })
        .collect()
}

/// A grid of square RGB images (`rows[r][c]`, each `size²`) with 2-pixel white gutters, as PNG.
pub fn write_grid(rows: &[Vec<Vec<u8>>], size: usize, path: &Path) -> Result<(), TrainError> {
    write_labelled_grid(&[], rows, size, path)
}

/// [`write_grid`] with each column's label in a band above it (none when `columns` is empty),
/// in the 3×5 font at the largest scale (up to 2) at which every label fits its column.
pub fn write_labelled_grid(
    columns: &[&str],
    rows: &[Vec<Vec<u8>>],
    size: usize,
    path: &Path,
) -> Result<(), TrainError> {
    use crate::plot::{text_height, text_width};
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0);
    let gap = 2;
    let widest = columns.iter().map(|l| text_width(l, 1)).max().unwrap_or(0);
    let scale = if 2 * widest <= size as i64 { 2 } else { 1 };
    let top = if columns.is_empty() { 0 } else { text_height(scale) as usize + 2 * gap };
    let mut canvas =
        crate::plot::Canvas::new(cols * (size + gap) + gap, top + rows.len() * (size + gap) + gap);
    for (c, label) in columns.iter().enumerate() {
        canvas.text((gap + c * (size + gap)) as i64, gap as i64, label, scale, [60; 3]);
    }
    for (r, row) in rows.iter().enumerate() {
        for (c, img) in row.iter().enumerate() {
            canvas.paste(gap + c * (size + gap), top + gap + r * (size + gap), size, size, img);
        }
    }
    canvas.write_png(path)
}

#[cfg(test)]
mod tests {
    use super::upgrade_provenance;
    use serde_json::json;

    #[test]
    fn provenance_is_filled_only_where_a_checkpoint_predates_it() {
        let current = json!({ "train": 1, "rig": "ben@00ff" });
        // An older checkpoint has no `rig`: it takes this run's and resumes.
        assert_eq!(upgrade_provenance(json!({ "train": 1 }), &current, &["rig"]), current);
        // A recorded, different rig stays, so the comparison that follows refuses it.
        let other = json!({ "train": 1, "rig": "ada@1234" });
        assert_eq!(upgrade_provenance(other.clone(), &current, &["rig"]), other);
    }
}
