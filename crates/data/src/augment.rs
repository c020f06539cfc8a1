//! Training-time image augmentation, as openpi and Diffusion Policy use it: a random shift of each view
//! (pad by repeating the border, crop back to the same size: DrQ's "random shift") and a colour jitter
//! (brightness and contrast). Each view of each sample draws its own parameters from a 64-bit key, so the
//! augmented stream is as deterministic as the unaugmented one. Applied after letterboxing, to the views
//! the model sees; never at inference.
//!
//! ```
//! use bridgevla_data::augment::Augment;
//! use bridgevla_data::image::RgbImage;
//! let mut img = RgbImage::new(2, 1, vec![10, 20, 30, 40, 50, 60]).unwrap();
//! let before = img.clone();
//! Augment::default().apply(&mut img, 7); // the default is no augmentation
//! assert_eq!(img, before);
//! ```

use serde::{Deserialize, Serialize};

use crate::image::RgbImage;

/// What a recipe's `[augment]` table asks for; every field defaults to off.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augment {
    /// Largest shift in pixels along each axis; each view moves by a uniform integer in `[-shift, shift]`.
    #[serde(default)]
    pub shift: usize,
    /// Each view's intensities are scaled by a factor uniform in `[1 - brightness, 1 + brightness]`.
    #[serde(default)]
    pub brightness: f64,
    /// Each view's intensities move from (factor > 1) or towards (< 1) the view's mean, with the factor
    /// uniform in `[1 - contrast, 1 + contrast]`.
    #[serde(default)]
    pub contrast: f64,
}

/// Parameters drawn for one view.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Draw {
    dx: isize,
    dy: isize,
    brightness: f64,
    contrast: f64,
}

/// SplitMix64 step: a uniform 64-bit value from a state that advances.
fn next(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn uniform(state: &mut u64) -> f64 {
    (next(state) >> 11) as f64 / (1u64 << 53) as f64
}

impl Augment {
    /// Whether this changes nothing (the default).
    pub fn is_identity(&self) -> bool {
        self.shift == 0 && self.brightness == 0.0 && self.contrast == 0.0
    }

    /// Checks the ranges: jitter amounts finite and in `[0, 1)`.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [("brightness", self.brightness), ("contrast", self.contrast)] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(format!("augment.{name} must be in [0, 1), got {v}"));
            }
        }
        Ok(())
    }

    fn draw(&self, key: u64) -> Draw {
        let mut s = key;
        let span = 2 * self.shift as u64 + 1;
        let dx = (next(&mut s) % span) as isize - self.shift as isize;
        let dy = (next(&mut s) % span) as isize - self.shift as isize;
        let brightness = 1.0 + self.brightness * (2.0 * uniform(&mut s) - 1.0);
        let contrast = 1.0 + self.contrast * (2.0 * uniform(&mut s) - 1.0);
        Draw {
            dx,
            dy,
            brightness,
            contrast,
        }
    }

    /// Augments `img` in place with the parameters drawn from `key`.
    pub fn apply(&self, img: &mut RgbImage, key: u64) {
        if self.is_identity() || img.width == 0 || img.height == 0 {
            return;
        }
        let d = self.draw(key);
        if d.dx != 0 || d.dy != 0 {
            shift(img, d.dx, d.dy);
        }
        if d.brightness != 1.0 || d.contrast != 1.0 {
            let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len() as f64;
            for v in &mut img.data {
                let x = ((*v as f64 - mean) * d.contrast + mean) * d.brightness;
                *v = x.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// Moves the content by `(dx, dy)` pixels (right and down positive); uncovered pixels repeat the border.
fn shift(img: &mut RgbImage, dx: isize, dy: isize) {
    let (w, h) = (img.width as isize, img.height as isize);
    let src = img.data.clone();
    for y in 0..h {
        let sy = (y - dy).clamp(0, h - 1);
        for x in 0..w {
            let sx = (x - dx).clamp(0, w - 1);
            let (o, i) = (((y * w + x) * 3) as usize, ((sy * w + sx) * 3) as usize);
            img.data[o..o + 3].copy_from_slice(&src[i..i + 3]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: usize, h: usize) -> RgbImage {
        let data = (0..w * h)
            .flat_map(|i| [(i % w * 7) as u8, (i / w * 11) as u8, ((i * 3) % 251) as u8])
            .collect();
        RgbImage::new(w, h, data).unwrap()
    }

    #[test]
    fn a_shift_moves_the_content_and_repeats_the_border() {
        let a = Augment {
            shift: 3,
            ..Default::default()
        };
        let original = gradient(9, 7);
        let mut seen = std::collections::HashSet::new();
        for key in 0..200u64 {
            let d = a.draw(key);
            seen.insert((d.dx, d.dy));
            let mut img = original.clone();
            a.apply(&mut img, key);
            for y in 0..7isize {
                for x in 0..9isize {
                    let (sx, sy) = ((x - d.dx).clamp(0, 8), (y - d.dy).clamp(0, 6));
                    let o = ((y * 9 + x) * 3) as usize;
                    let i = ((sy * 9 + sx) * 3) as usize;
                    assert_eq!(
                        img.data[o..o + 3],
                        original.data[i..i + 3],
                        "key {key} at ({x}, {y})"
                    );
                }
            }
        }
        // Every shift in [-3, 3]² is drawn, and nothing beyond it.
        assert_eq!(seen.len(), 49);
        assert!(seen.iter().all(|(x, y)| x.abs() <= 3 && y.abs() <= 3));
    }

    #[test]
    fn jitter_scales_intensities_within_its_range_and_is_deterministic() {
        let a = Augment {
            brightness: 0.2,
            ..Default::default()
        };
        let original = RgbImage::new(4, 4, vec![100; 48]).unwrap();
        let mut means = Vec::new();
        for key in 0..100u64 {
            let mut img = original.clone();
            a.apply(&mut img, key);
            let mut again = original.clone();
            a.apply(&mut again, key);
            assert_eq!(img, again);
            // A flat image only sees the brightness factor.
            assert!(
                img.data.iter().all(|&v| (80..=120).contains(&v)),
                "key {key}: {:?}",
                &img.data[..3]
            );
            means.push(img.data[0]);
        }
        assert!(means.iter().any(|&v| v < 95) && means.iter().any(|&v| v > 105));
    }

    #[test]
    fn contrast_keeps_the_mean_and_scales_deviations() {
        let a = Augment {
            contrast: 0.5,
            ..Default::default()
        };
        let original = RgbImage::new(2, 1, vec![50, 50, 50, 150, 150, 150]).unwrap();
        for key in 0..50u64 {
            let f = a.draw(key).contrast;
            let mut img = original.clone();
            a.apply(&mut img, key);
            assert_eq!(img.data[0], (100.0 - 50.0 * f).round() as u8);
            assert_eq!(img.data[3], (100.0 + 50.0 * f).round() as u8);
        }
    }

    #[test]
    fn ranges_are_validated() {
        assert!(Augment::default().validate().is_ok());
        let bad = Augment {
            brightness: 1.5,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("augment.brightness"));
        let nan = Augment {
            contrast: f64::NAN,
            ..Default::default()
        };
        assert!(nan.validate().unwrap_err().contains("augment.contrast"));
    }
}
