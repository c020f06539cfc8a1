//! LLaVA-style conversations with JPEG images written by Pillow (`tools/data/make_vl_fixture.py`), and
//! damaged images (cut short, a flipped byte, an impossible size) named by file, record by record.

use std::path::Path;

use bridgevla_data::image::{RgbImage, encode_png};
use bridgevla_data::vl::{Role, VlDataset};

#[test]
fn conversations_and_jpeg_images() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/vl");
    let ds = VlDataset::open(&root.join("conversations.json"), None).unwrap();
    assert_eq!(ds.len(), 2);
    let a = ds.get(0).unwrap();
    assert_eq!((a.images[0].width, a.images[0].height), (24, 16));
    let p = a.images[0].pixel(12, 8);
    assert!(
        (p[0] as i32 - 200).abs() <= 3 && (p[1] as i32 - 30).abs() <= 3 && (p[2] as i32 - 40).abs() <= 3,
        "{p:?}"
    );
    let b = ds.get(1).unwrap();
    assert_eq!(b.images.len(), 2);
    // Greyscale JPEG comes back as RGB with equal channels.
    let g = b.images[1].pixel(4, 4);
    assert!(
        g[0] == g[1] && g[1] == g[2] && (g[0] as i32 - 90).abs() <= 2,
        "{g:?}"
    );
    assert_eq!(b.turns.iter().filter(|t| t.role == Role::Assistant).count(), 2);
    assert_eq!(b.turns[3].text, "Yes.");
}

/// `src` with the first `frac` of its bytes.
fn cut(src: &[u8], frac: f64) -> Vec<u8> {
    src[..(src.len() as f64 * frac) as usize].to_vec()
}

#[test]
fn a_corrupt_image_names_its_file_and_the_other_records_still_load() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/vl");
    let jpg = std::fs::read(fixture.join("red.jpg")).unwrap();
    let img = RgbImage::new(16, 8, (0..16 * 8 * 3).map(|i| (i * 7 % 251) as u8).collect()).unwrap();
    let png = encode_png(&img).unwrap();
    let mut flipped = png.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0xff;
    // A JPEG header claiming 65000×65000 pixels (a 12 GB decode) is refused, not allocated.
    let mut huge = jpg.clone();
    let sof = huge.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
    huge[sof + 5..sof + 9].copy_from_slice(&[0xFD, 0xE8, 0xFD, 0xE8]);
    let dir = tempfile::tempdir().unwrap();
    let files: [(&str, Vec<u8>); 5] = [
        ("good.jpg", jpg.clone()),
        ("cut.jpg", cut(&jpg, 0.6)),
        ("cut.png", cut(&png, 0.6)),
        ("flipped.png", flipped),
        ("huge.jpg", huge),
    ];
    let mut records = Vec::new();
    for (name, bytes) in &files {
        std::fs::write(dir.path().join(name), bytes).unwrap();
        records.push(serde_json::json!({"id": name, "image": name, "conversations": [
            {"from": "human", "value": "<image>\nColour?"}, {"from": "gpt", "value": "Red."}]}));
    }
    let json = dir.path().join("vl.json");
    std::fs::write(&json, serde_json::to_string(&records).unwrap()).unwrap();
    let ds = VlDataset::open(&json, None).unwrap();
    let red = |ds: &VlDataset| (ds.get(0).unwrap().images[0].pixel(12, 8)[0] as i32 - 200).abs() <= 3;
    assert!(red(&ds));
    for (i, (name, _)) in files.iter().enumerate().skip(1) {
        let err = ds.get(i).unwrap_err().to_string();
        assert!(err.contains(name), "{name}: {err}");
    }
    for i in [1, 2] {
        let err = ds.get(i).unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");
    }
    // Refused from the header, before any decoding at that size.
    let err = ds.get(4).unwrap_err().to_string();
    assert!(err.contains("claims 65000×65000"), "{err}");
    // The bad records leave the good one as it was.
    assert!(red(&ds));
}
