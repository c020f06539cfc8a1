//! Image strips of rollouts: PNG files of single views and montages (frames side by side).
//!
//! Shapes: a montage of `n` frames of `h × w × 3` laid out in `cols` columns is
//! `ceil(n / cols)·h × cols·w × 3`.
//!
//! ```
//! use bridgevla_sim::{media::montage, render::Rgb};
//! let a = Rgb { width: 2, height: 1, pixels: vec![1, 1, 1, 2, 2, 2] };
//! let m = montage(&[a.clone(), a.clone(), a], 2);
//! assert_eq!((m.width, m.height), (4, 2));
//! assert_eq!(m.at(2, 1), [0, 0, 0]); // the empty fourth cell
//! assert_eq!(m.at(3, 0), [2, 2, 2]);
//! ```

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use crate::error::{Result, SimError};
use crate::render::Rgb;

pub fn montage(frames: &[Rgb], cols: usize) -> Rgb {
    let Some(first) = frames.first() else {
        return Rgb::black(1, 1);
    };
    let (w, h) = (first.width as usize, first.height as usize);
    let cols = cols.max(1).min(frames.len());
    let rows = frames.len().div_ceil(cols);
    let mut out = Rgb::black((cols * w) as u32, (rows * h) as u32);
    let stride = cols * w * 3;
    for (i, f) in frames.iter().enumerate() {
        let (r, c) = (i / cols, i % cols);
        for y in 0..h.min(f.height as usize) {
            let src = &f.pixels[y * f.width as usize * 3..][..w.min(f.width as usize) * 3];
            let dst = (r * h + y) * stride + c * w * 3;
            out.pixels[dst..dst + src.len()].copy_from_slice(src);
        }
    }
    out
}

pub fn write_png(path: &Path, img: &Rgb) -> Result<()> {
    let file = File::create(path).map_err(SimError::io(path))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let err = |e: png::EncodingError| SimError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut w = enc.write_header().map_err(err)?;
    w.write_image_data(&img.pixels).map_err(err)?;
    w.finish().map_err(err)
}
