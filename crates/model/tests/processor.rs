//! The image processor against transformers' `Qwen2VLImageProcessor` (Pillow bicubic) on images
//! that need shrinking, growing and odd sizes (fixtures from `tools/qwen/make_fixtures.py`):
//! grids must match exactly and pixel values to one intensity level.

use std::path::{Path, PathBuf};

use bridgevla_model::qwen2_5_vl::processor::{ImageProcessor, load_rgb};
use candle_core::{DType, Device};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen/resize")
}

#[test]
fn smart_resize_and_bicubic_match_transformers() {
    let p = ImageProcessor::from_file(&dir().join("preprocessor_config.json")).unwrap();
    let r = candle_core::safetensors::load(dir().join("reference.safetensors"), &Device::Cpu).unwrap();
    // One intensity level after CLIP normalisation: 1/255/std, std ≈ 0.26.
    let level = 1.0 / 255.0 / 0.26;
    for name in ["down", "up", "odd"] {
        let (rgb, h, w) = load_rgb(&dir().join(format!("{name}.png"))).unwrap();
        let out = p.preprocess(&rgb, h, w).unwrap();
        let grid: Vec<i64> = r[&format!("{name}.image_grid_thw")]
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(
            out.grid.iter().map(|&g| g as i64).collect::<Vec<_>>(),
            grid,
            "{name}: grid"
        );
        let reference: Vec<f32> = r[&format!("{name}.pixel_values")]
            .to_dtype(DType::F32)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(reference.len(), out.patches.len(), "{name}: patch count");
        let worst = out
            .patches
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        eprintln!("{name}: worst pixel difference {worst:.4} (one level = {level:.4})");
        // f16 storage of the reference adds up to ~0.001.
        assert!(
            worst <= level * 1.01 + 2e-3,
            "{name}: worst pixel difference {worst} > one level {level}"
        );
    }
}

#[test]
fn smart_resize_rules() {
    let p = ImageProcessor::default();
    assert_eq!(p.smart_resize(224, 224).unwrap(), (224, 224));
    // Halves round to even like Python's round(): 70/28 = 2.5 -> 2, 98/28 = 3.5 -> 4.
    assert_eq!(p.smart_resize(70, 98).unwrap(), (56, 112));
    // Too few pixels grows to at least min_pixels.
    let (h, w) = p.smart_resize(10, 10).unwrap();
    assert!(h * w >= 56 * 56 && h % 28 == 0 && w % 28 == 0);
    assert!(
        p.smart_resize(10, 2500).is_err(),
        "aspect ratio above 200 is refused"
    );
}
