//! LLaVA-style conversations with JPEG images written by Pillow (`tools/data/make_vl_fixture.py`).

use std::path::Path;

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
