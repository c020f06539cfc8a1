//! Bicubic resizing exactly as Pillow does it (what transformers' Qwen2VLImageProcessor calls).
//!
//! Shapes: `rgb: (h, w, 3)` u8 -> `(out_h, out_w, 3)` u8. Pillow's algorithm: a separable
//! convolution with the Keys cubic (a = −0.5), its support widened by the scale when shrinking
//! (antialiasing), weights normalised per output pixel and quantised to 22-bit fixed point; the
//! horizontal pass runs first (on the rows the vertical pass needs) and each pass rounds to u8.
//!
//! ```
//! use bridgevla_model::qwen2_5_vl::resize::resize_bicubic;
//! // Same size: Pillow returns a copy.
//! let px = vec![10u8, 20, 30, 40, 50, 60];
//! assert_eq!(resize_bicubic(&px, 1, 2, 1, 2), px);
//! // A flat image stays flat at any size.
//! assert!(resize_bicubic(&[7u8; 3 * 4 * 4], 4, 4, 3, 5).iter().all(|&v| v == 7));
//! ```

const PRECISION_BITS: u32 = 32 - 8 - 2;

fn bicubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// Per output pixel: first source index and fixed-point weights.
fn coeffs(in_size: usize, out_size: usize) -> Vec<(usize, Vec<i64>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    (0..out_size)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let ss = 1.0 / filterscale;
            // Pillow truncates toward zero with `(int)`; the operands are positive where it matters.
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
            let w: Vec<f64> = (xmin..xmax)
                .map(|x| bicubic((x as f64 - center + 0.5) * ss))
                .collect();
            let total: f64 = w.iter().sum();
            let fixed = w
                .iter()
                .map(|&k| {
                    let k = if total != 0.0 { k / total } else { k };
                    let v = k * (1u64 << PRECISION_BITS) as f64;
                    (if v < 0.0 { v - 0.5 } else { v + 0.5 }) as i64
                })
                .collect();
            (xmin, fixed)
        })
        .collect()
}

fn clip8(v: i64) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes an interleaved u8 image of `channels` channels from `(h, w)` to `(out_h, out_w)`.
pub fn resize_bicubic(px: &[u8], h: usize, w: usize, out_h: usize, out_w: usize) -> Vec<u8> {
    resize_bicubic_channels(px, h, w, 3, out_h, out_w)
}

/// As [`resize_bicubic`] with any channel count.
pub fn resize_bicubic_channels(
    px: &[u8],
    h: usize,
    w: usize,
    ch: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<u8> {
    let half = 1i64 << (PRECISION_BITS - 1);
    let vert = coeffs(h, out_h);
    // Rows of the source the vertical pass reads.
    let (y_first, y_last) = if out_h != h {
        let last = vert.last().map(|(s, k)| s + k.len()).unwrap_or(0);
        (vert.first().map(|(s, _)| *s).unwrap_or(0), last)
    } else {
        (0, h)
    };
    let (tmp, tw) = if out_w != w {
        let horiz = coeffs(w, out_w);
        let mut tmp = vec![0u8; (y_last - y_first) * out_w * ch];
        for y in y_first..y_last {
            for (xx, (xmin, k)) in horiz.iter().enumerate() {
                for c in 0..ch {
                    let mut acc = half;
                    for (j, kk) in k.iter().enumerate() {
                        acc += px[(y * w + xmin + j) * ch + c] as i64 * kk;
                    }
                    tmp[((y - y_first) * out_w + xx) * ch + c] = clip8(acc);
                }
            }
        }
        (tmp, out_w)
    } else {
        (px[y_first * w * ch..y_last * w * ch].to_vec(), w)
    };
    if out_h == h {
        return tmp;
    }
    let mut out = vec![0u8; out_h * tw * ch];
    for (yy, (ymin, k)) in vert.iter().enumerate() {
        for x in 0..tw {
            for c in 0..ch {
                let mut acc = half;
                for (j, kk) in k.iter().enumerate() {
                    acc += tmp[((ymin - y_first + j) * tw + x) * ch + c] as i64 * kk;
                }
                out[(yy * tw + x) * ch + c] = clip8(acc);
            }
        }
    }
    out
}
