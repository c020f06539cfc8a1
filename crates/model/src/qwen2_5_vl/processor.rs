//! The image processor of Qwen2.5-VL (transformers' `Qwen2VLImageProcessor`).
//!
//! Shapes: an RGB image `(H, W, 3)` u8 -> smart resize to `(h, w)`, multiples of
//! `patch · merge` within `[min_pixels, max_pixels]` -> bicubic (Pillow) -> `x/255`, CLIP mean/std
//! -> the still image duplicated to `temporal_patch_size` frames -> `(t·gh·gw, C·T·p·p)` patches with
//! each `merge × merge` group contiguous, and the grid `(t, gh, gw) = (1, h/p, w/p)`.
//!
//! ```
//! use bridgevla_model::qwen2_5_vl::processor::ImageProcessor;
//! let p = ImageProcessor::default();
//! assert_eq!(p.smart_resize(224, 224).unwrap(), (224, 224)); // already valid: identity
//! assert_eq!(p.smart_resize(28, 42).unwrap(), (56, 84)); // below min_pixels: grown, then ceil to 28
//! assert_eq!(p.smart_resize(1080, 1920).unwrap(), (728, 1316)); // shrunk below max_pixels
//! ```

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::Deserialize;

use super::resize::resize_bicubic;
use crate::error::{ModelError, Result};

/// CLIP normalisation (OPENAI_CLIP_MEAN / STD), Qwen's defaults, with the digits transformers
/// writes (parsed to the same f32 as Python's).
#[allow(clippy::excessive_precision)]
pub const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
#[allow(clippy::excessive_precision)]
pub const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_58, 0.275_777_11];

/// `size` as newer transformers store it.
#[derive(Debug, Clone, Deserialize)]
struct SizeFile {
    shortest_edge: Option<u64>,
    longest_edge: Option<u64>,
}

/// `preprocessor_config.json` as stored (both the hub's `min_pixels`/`max_pixels` and `size`).
#[derive(Debug, Clone, Deserialize)]
struct PreprocessorFile {
    min_pixels: Option<u64>,
    max_pixels: Option<u64>,
    size: Option<SizeFile>,
    patch_size: Option<usize>,
    temporal_patch_size: Option<usize>,
    merge_size: Option<usize>,
    image_mean: Option<Vec<f32>>,
    image_std: Option<Vec<f32>>,
    rescale_factor: Option<f64>,
}

/// The runtime image processor.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageProcessor {
    pub min_pixels: u64,
    pub max_pixels: u64,
    pub patch_size: usize,
    pub temporal_patch_size: usize,
    pub merge_size: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub rescale_factor: f64,
}

impl Default for ImageProcessor {
    /// Qwen2VLImageProcessor's defaults (the values Qwen2.5-VL-3B-Instruct ships).
    fn default() -> Self {
        Self {
            min_pixels: 56 * 56,
            max_pixels: 28 * 28 * 1280,
            patch_size: 14,
            temporal_patch_size: 2,
            merge_size: 2,
            mean: CLIP_MEAN,
            std: CLIP_STD,
            rescale_factor: 1.0 / 255.0,
        }
    }
}

/// One preprocessed image.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessedImage {
    /// `(t·gh·gw) × (C·T·p·p)` row-major.
    pub patches: Vec<f32>,
    /// `(t, gh, gw)` in patches.
    pub grid: [usize; 3],
}

impl ImageProcessor {
    /// Reads `preprocessor_config.json`; absent fields keep transformers' defaults.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|error| ModelError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        let f: PreprocessorFile = serde_json::from_str(&text).map_err(|error| ModelError::Json {
            path: path.to_path_buf(),
            error,
        })?;
        let d = Self::default();
        let three = |v: Option<Vec<f32>>, field: &str, default: [f32; 3]| -> Result<[f32; 3]> {
            match v {
                None => Ok(default),
                Some(v) if v.len() == 3 => Ok([v[0], v[1], v[2]]),
                Some(v) => Err(ModelError::InvalidConfig {
                    path: path.to_path_buf(),
                    field: field.into(),
                    reason: format!("expected 3 values, got {}", v.len()),
                }),
            }
        };
        let size = f.size.as_ref();
        let p = Self {
            min_pixels: f
                .min_pixels
                .or(size.and_then(|s| s.shortest_edge))
                .unwrap_or(d.min_pixels),
            max_pixels: f
                .max_pixels
                .or(size.and_then(|s| s.longest_edge))
                .unwrap_or(d.max_pixels),
            patch_size: f.patch_size.unwrap_or(d.patch_size),
            temporal_patch_size: f.temporal_patch_size.unwrap_or(d.temporal_patch_size),
            merge_size: f.merge_size.unwrap_or(d.merge_size),
            mean: three(f.image_mean, "image_mean", d.mean)?,
            std: three(f.image_std, "image_std", d.std)?,
            rescale_factor: f.rescale_factor.unwrap_or(d.rescale_factor),
        };
        if p.patch_size == 0 || p.merge_size == 0 || p.temporal_patch_size == 0 {
            return Err(ModelError::InvalidConfig {
                path: path.to_path_buf(),
                field: "patch_size/merge_size/temporal_patch_size".into(),
                reason: "must be positive".into(),
            });
        }
        Ok(p)
    }

    /// transformers' `smart_resize(height, width)` with `factor = patch · merge`; Python's `round`
    /// rounds halves to even, which matters for sizes like 42 px at factor 28.
    pub fn smart_resize(&self, height: usize, width: usize) -> Result<(usize, usize)> {
        let factor = (self.patch_size * self.merge_size) as f64;
        let (h, w) = (height as f64, width as f64);
        if height == 0 || width == 0 || h.max(w) / h.min(w) > 200.0 {
            return Err(ModelError::Shape {
                op: "smart_resize",
                expected: "a non-empty image with aspect ratio at most 200".into(),
                got: format!("{height}×{width}"),
            });
        }
        let mut hb = (h / factor).round_ties_even() * factor;
        let mut wb = (w / factor).round_ties_even() * factor;
        if hb * wb > self.max_pixels as f64 {
            let beta = (h * w / self.max_pixels as f64).sqrt();
            hb = factor.max((h / beta / factor).floor() * factor);
            wb = factor.max((w / beta / factor).floor() * factor);
        } else if hb * wb < self.min_pixels as f64 {
            let beta = (self.min_pixels as f64 / (h * w)).sqrt();
            hb = (h * beta / factor).ceil() * factor;
            wb = (w * beta / factor).ceil() * factor;
        }
        Ok((hb as usize, wb as usize))
    }

    /// Resizes (Qwen's smart resize), normalises and patchifies one RGB image `(h, w, 3)`.
    pub fn preprocess(&self, rgb: &[u8], height: usize, width: usize) -> Result<ProcessedImage> {
        if rgb.len() != height * width * 3 {
            return Err(ModelError::Shape {
                op: "ImageProcessor::preprocess",
                expected: format!("{height}×{width}×3 = {} bytes", height * width * 3),
                got: format!("{}", rgb.len()),
            });
        }
        let (h, w) = self.smart_resize(height, width)?;
        let resized = if (h, w) == (height, width) {
            rgb.to_vec()
        } else {
            resize_bicubic(rgb, height, width, h, w)
        };
        Ok(self.patchify(&resized, h, w))
    }

    /// Normalises and patchifies an image already at a valid size (multiples of `patch · merge`).
    pub fn patchify(&self, rgb: &[u8], h: usize, w: usize) -> ProcessedImage {
        let (p, m, tp) = (self.patch_size, self.merge_size, self.temporal_patch_size);
        let (gh, gw) = (h / p, w / p);
        // Normalised planes (C, h, w) in f32, as transformers computes them.
        let mut planes = vec![0f32; 3 * h * w];
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let v = (rgb[(y * w + x) * 3 + c] as f64 * self.rescale_factor) as f32;
                    planes[(c * h + y) * w + x] = (v - self.mean[c]) / self.std[c];
                }
            }
        }
        let dim = 3 * tp * p * p;
        let mut patches = Vec::with_capacity(gh * gw * dim);
        // Order (gh/m, gw/m, m, m) over patches; inside a patch (C, T, p, p); T copies one frame.
        for br in 0..gh / m {
            for bc in 0..gw / m {
                for ir in 0..m {
                    for ic in 0..m {
                        let (r0, c0) = ((br * m + ir) * p, (bc * m + ic) * p);
                        for c in 0..3 {
                            for _t in 0..tp {
                                for y in 0..p {
                                    let row = (c * h + r0 + y) * w + c0;
                                    patches.extend_from_slice(&planes[row..row + p]);
                                }
                            }
                        }
                    }
                }
            }
        }
        ProcessedImage {
            patches,
            grid: [1, gh, gw],
        }
    }

    /// Stacks processed images into `pixel_values: (Σ patches, C·T·p·p)` and their grids.
    pub fn batch(&self, images: &[ProcessedImage], device: &Device) -> Result<(Tensor, Vec<[usize; 3]>)> {
        let dim = 3 * self.temporal_patch_size * self.patch_size * self.patch_size;
        let data: Vec<f32> = images.iter().flat_map(|i| i.patches.iter().copied()).collect();
        let rows = data.len() / dim;
        Ok((
            Tensor::from_vec(data, (rows, dim), device)?,
            images.iter().map(|i| i.grid).collect(),
        ))
    }
}

/// Decodes an image file (PNG or JPEG) to RGB8, `(h, w, 3)`; the error names the file.
pub fn load_rgb(path: &Path) -> Result<(Vec<u8>, usize, usize)> {
    let err = |reason: String| ModelError::Image {
        path: PathBuf::from(path),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|error| ModelError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    let img = image::load_from_memory(&bytes).map_err(|e| err(format!("cannot decode: {e}")))?;
    let rgb = img.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    Ok((rgb.into_raw(), h, w))
}
