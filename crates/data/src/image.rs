//! RGB images as plain buffers: `RgbImage` is u8 `height × width × 3`, row-major, no padding.
//! PNG encode/decode (LeRobot stores `image` features as PNG bytes in parquet) and the letterbox
//! that every view goes through before the model (SPEC §4): scale to fit a `size × size` square
//! keeping the aspect ratio (bilinear, pixel centres aligned), centre, pad black.
//!
//! ```
//! use bridgevla_data::image::{letterbox, RgbImage};
//! // A 4×2 white image letterboxed to 4×4: rows 0 and 3 are black padding, rows 1–2 white.
//! let img = RgbImage::new(4, 2, vec![255; 4 * 2 * 3]).unwrap();
//! let out = letterbox(&img, 4);
//! assert_eq!((out.width, out.height), (4, 4));
//! assert_eq!(out.pixel(0, 0), [0, 0, 0]);
//! assert_eq!(out.pixel(0, 1), [255, 255, 255]);
//! assert_eq!(out.pixel(3, 2), [255, 255, 255]);
//! assert_eq!(out.pixel(3, 3), [0, 0, 0]);
//! ```

use std::io::Cursor;

/// An 8-bit RGB image, `height × width × 3` row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Wraps a buffer; `None` when its length is not `width * height * 3`.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Option<Self> {
        (data.len() == width * height * 3).then_some(RgbImage { width, height, data })
    }

    /// An all-black image (the blank wrist view of human data).
    pub fn black(width: usize, height: usize) -> Self {
        RgbImage {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    /// The pixel at column `x`, row `y`.
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// The largest decoded JPEG accepted, in bytes (an 8K RGB frame is about 100 MB).
const MAX_DECODED_BYTES: usize = 256 << 20;

/// Encodes as an 8-bit RGB PNG (fast compression: these are training frames, not archives).
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width as u32, img.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut writer = enc.write_header().map_err(|e| e.to_string())?;
        writer.write_image_data(&img.data).map_err(|e| e.to_string())?;
        writer.finish().map_err(|e| e.to_string())?;
    }
    Ok(out)
}

/// Decodes a PNG of any 8/16-bit colour type into RGB (grey is replicated, alpha dropped).
pub fn decode_png(bytes: &[u8]) -> Result<RgbImage, String> {
    let mut dec = png::Decoder::new(Cursor::new(bytes));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let eof = |e: png::DecodingError| match e {
        png::DecodingError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            format!(
                "PNG data ends early ({} bytes): the file is truncated",
                bytes.len()
            )
        }
        e => e.to_string(),
    };
    let mut reader = dec.read_info().map_err(eof)?;
    let size = reader.output_buffer_size().ok_or("PNG too large")?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(eof)?;
    let (w, h) = (info.width as usize, info.height as usize);
    buf.truncate(info.buffer_size());
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return Err("indexed PNG was not expanded".into()),
    };
    let mut data = Vec::with_capacity(w * h * 3);
    for px in buf.chunks_exact(channels) {
        match channels {
            1 | 2 => data.extend_from_slice(&[px[0], px[0], px[0]]),
            _ => data.extend_from_slice(&px[..3]),
        }
    }
    RgbImage::new(w, h, data).ok_or_else(|| "PNG size does not match its header".to_string())
}

/// Decodes PNG or JPEG bytes (by their magic number) into RGB: LeRobot `image` columns hold
/// either, depending on the tool that wrote them.
pub fn decode_image(bytes: &[u8]) -> Result<RgbImage, String> {
    if bytes.starts_with(b"\x89PNG") {
        return decode_png(bytes);
    }
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Err("neither PNG nor JPEG".into());
    }
    let mut dec = jpeg_decoder::Decoder::new(bytes);
    let jpeg_err = |e: jpeg_decoder::Error| match e {
        jpeg_decoder::Error::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            format!(
                "JPEG data ends early ({} bytes): the file is truncated",
                bytes.len()
            )
        }
        e => e.to_string(),
    };
    // A damaged header can claim up to 65535×65535 pixels, and the decoder's own size limit is only
    // checked after decoding every scan at that size (minutes): refuse from the header instead.
    dec.read_info().map_err(jpeg_err)?;
    if let Some(info) = dec.info() {
        let decoded = info.width as usize * info.height as usize * 3;
        if decoded > MAX_DECODED_BYTES {
            return Err(format!(
                "JPEG header claims {}×{} pixels ({decoded} bytes decoded, at most {MAX_DECODED_BYTES})",
                info.width, info.height
            ));
        }
    }
    let pixels = dec.decode().map_err(jpeg_err)?;
    let info = dec.info().ok_or("no JPEG header")?;
    let (w, h) = (info.width as usize, info.height as usize);
    let data = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => pixels,
        jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
        other => return Err(format!("unsupported JPEG pixel format {other:?}")),
    };
    RgbImage::new(w, h, data).ok_or_else(|| "JPEG size does not match its header".to_string())
}

/// Bilinear resize to `width × height` with pixel centres aligned (OpenCV's `INTER_LINEAR`
/// convention, no antialiasing).
pub fn resize_bilinear(img: &RgbImage, width: usize, height: usize) -> RgbImage {
    if img.width == width && img.height == height {
        return img.clone();
    }
    let mut out = vec![0u8; width * height * 3];
    if img.width == 0 || img.height == 0 {
        return RgbImage {
            width,
            height,
            data: out,
        };
    }
    let sx = img.width as f32 / width as f32;
    let sy = img.height as f32 / height as f32;
    // Precompute the horizontal taps once per column: the inner loop is then two lerps.
    let xs: Vec<(usize, usize, f32)> = (0..width)
        .map(|x| {
            let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (img.width - 1) as f32);
            let x0 = fx.floor() as usize;
            (x0, (x0 + 1).min(img.width - 1), fx - x0 as f32)
        })
        .collect();
    for y in 0..height {
        let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (img.height - 1) as f32);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(img.height - 1);
        let wy = fy - y0 as f32;
        let r0 = &img.data[y0 * img.width * 3..(y0 + 1) * img.width * 3];
        let r1 = &img.data[y1 * img.width * 3..(y1 + 1) * img.width * 3];
        let dst = &mut out[y * width * 3..(y + 1) * width * 3];
        for (x, &(x0, x1, wx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let top = r0[x0 * 3 + c] as f32 * (1.0 - wx) + r0[x1 * 3 + c] as f32 * wx;
                let bot = r1[x0 * 3 + c] as f32 * (1.0 - wx) + r1[x1 * 3 + c] as f32 * wx;
                dst[x * 3 + c] = (top * (1.0 - wy) + bot * wy).round() as u8;
            }
        }
    }
    RgbImage {
        width,
        height,
        data: out,
    }
}

/// A view as the model takes it: `data` (`height × width × 3`) letterboxed to `size²`, or a black square
/// when the view is missing or malformed (the blank wrist view of SPEC §4). Shared by the loader's callers,
/// the server and closed-loop evaluation, so every path feeds the model the same pixels.
pub fn square_view(width: usize, height: usize, data: &[u8], size: usize) -> Vec<u8> {
    match RgbImage::new(width, height, data.to_vec()) {
        Some(img) if width > 0 && height > 0 => letterbox(&img, size).data,
        _ => vec![0; size * size * 3],
    }
}

/// Where the scaled image sits inside the letterboxed square: offset and scaled size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LetterboxGeometry {
    pub scaled_width: usize,
    pub scaled_height: usize,
    pub offset_x: usize,
    pub offset_y: usize,
}

/// The geometry of letterboxing a `width × height` image into a `size × size` square.
pub fn letterbox_geometry(width: usize, height: usize, size: usize) -> LetterboxGeometry {
    let scale = size as f64 / width.max(height).max(1) as f64;
    let sw = ((width as f64 * scale).round() as usize).clamp(1, size);
    let sh = ((height as f64 * scale).round() as usize).clamp(1, size);
    LetterboxGeometry {
        scaled_width: sw,
        scaled_height: sh,
        offset_x: (size - sw) / 2,
        offset_y: (size - sh) / 2,
    }
}

/// Letterboxes into a black `size × size` square (SPEC §4); the one function the loader and the
/// server share, so training and serving see identical pixels.
pub fn letterbox(img: &RgbImage, size: usize) -> RgbImage {
    let g = letterbox_geometry(img.width, img.height, size);
    let scaled = resize_bilinear(img, g.scaled_width, g.scaled_height);
    let mut out = RgbImage::black(size, size);
    for y in 0..g.scaled_height {
        let src = &scaled.data[y * g.scaled_width * 3..(y + 1) * g.scaled_width * 3];
        let start = ((y + g.offset_y) * size + g.offset_x) * 3;
        out.data[start..start + src.len()].copy_from_slice(src);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_is_lossless() {
        let data: Vec<u8> = (0..5 * 3 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let img = RgbImage::new(5, 3, data).unwrap();
        let back = decode_png(&encode_png(&img).unwrap()).unwrap();
        assert_eq!(back, img);
    }

    #[test]
    fn corrupt_png_is_an_error() {
        let img = RgbImage::black(4, 4);
        let mut bytes = encode_png(&img).unwrap();
        bytes.truncate(bytes.len() / 2);
        assert!(decode_png(&bytes).is_err());
    }

    #[test]
    fn resize_by_two_averages_neighbours() {
        // 2×1 → 4×1 with aligned centres: samples at 0.25-px offsets: [a, .75a+.25b, .25a+.75b, b].
        let img = RgbImage::new(2, 1, vec![0, 0, 0, 200, 200, 200]).unwrap();
        let out = resize_bilinear(&img, 4, 1);
        assert_eq!(
            out.data.iter().step_by(3).copied().collect::<Vec<_>>(),
            vec![0, 50, 150, 200]
        );
    }

    #[test]
    fn letterbox_of_a_tall_image_pads_left_and_right() {
        let img = RgbImage::new(2, 8, vec![100; 2 * 8 * 3]).unwrap();
        let g = letterbox_geometry(2, 8, 4);
        assert_eq!(
            g,
            LetterboxGeometry {
                scaled_width: 1,
                scaled_height: 4,
                offset_x: 1,
                offset_y: 0
            }
        );
        let out = letterbox(&img, 4);
        assert_eq!(out.pixel(0, 2), [0, 0, 0]);
        assert_eq!(out.pixel(1, 2), [100, 100, 100]);
        assert_eq!(out.pixel(2, 2), [0, 0, 0]);
    }
}
