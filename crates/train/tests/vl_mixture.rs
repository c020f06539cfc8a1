//! The vision-language mixture keeps its good records and names the bad ones: a record whose image is cut
//! short or missing is left out (once reported), its draws move on along the same seeded stream, and a
//! mixture with nothing usable is an error. (A record without a question or an answer is refused when
//! the file opens, by `VlDataset::open`.)

use std::path::{Path, PathBuf};

use bridgevla_train::recipe::VlEntry;
use bridgevla_train::vl_mixture::VlMixture;

fn red_jpeg() -> Vec<u8> {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/tests/fixtures/vl/red.jpg");
    std::fs::read(fixture).unwrap()
}

/// A LLaVA-style file of `records` (image name, its bytes or none: not written) in `dir`.
fn vl_file(dir: &Path, records: &[(&str, Option<Vec<u8>>)]) -> PathBuf {
    let mut json = Vec::new();
    for (name, bytes) in records {
        if let Some(bytes) = bytes {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
        let turns = [
            serde_json::json!({"from": "human", "value": format!("<image>\nWhat is {name}?")}),
            serde_json::json!({"from": "gpt", "value": format!("{name} is red.")}),
        ];
        json.push(serde_json::json!({"id": name, "image": name, "conversations": turns}));
    }
    let path = dir.join("vl.json");
    std::fs::write(&path, serde_json::to_string(&json).unwrap()).unwrap();
    path
}

fn entry(path: PathBuf) -> Vec<VlEntry> {
    vec![VlEntry {
        path,
        image_root: None,
        weight: 1.0,
    }]
}

#[test]
fn bad_records_are_named_once_and_every_draw_is_a_good_record() {
    let jpg = red_jpeg();
    let cut = jpg[..jpg.len() * 6 / 10].to_vec();
    let dir = tempfile::tempdir().unwrap();
    let path = vl_file(
        dir.path(),
        &[
            ("a.jpg", Some(jpg.clone())),
            ("cut.jpg", Some(cut)),
            ("b.jpg", Some(jpg)),
            ("gone.jpg", None),
        ],
    );
    let mix = VlMixture::open(&entry(path.clone()), 7, 32).unwrap();
    let items: Vec<_> = (0..40).map(|g| mix.item(g).unwrap()).collect();
    for (g, it) in items.iter().enumerate() {
        assert_eq!(it.global_id, g as u64);
        assert!(
            it.answer == "a.jpg is red." || it.answer == "b.jpg is red.",
            "sample {g} drew {:?}",
            it.answer
        );
        assert_eq!(it.images.len(), 1);
        assert_eq!(it.images[0].len(), 32 * 32 * 3);
    }
    // Both bad records were drawn (40 samples over 4 records) and each is named once.
    let skipped = mix.skipped();
    let mut names: Vec<_> = skipped.iter().map(|s| s.record).collect();
    names.sort();
    assert_eq!(names, vec![1, 3], "{skipped:?}");
    assert!(skipped.iter().all(|s| s.dataset == path));
    let cut = skipped.iter().find(|s| s.record == 1).unwrap();
    assert!(cut.error.contains("cut.jpg"), "{}", cut.error);
    let gone = skipped.iter().find(|s| s.record == 3).unwrap();
    assert!(gone.error.contains("gone.jpg"), "{}", gone.error);
    // The stream is the seed's and the data's: a second mixture draws the very same samples.
    let again = VlMixture::open(&entry(path), 7, 32).unwrap();
    for (g, it) in items.iter().enumerate() {
        let b = again.item(g as u64).unwrap();
        assert_eq!((&b.answer, &b.images), (&it.answer, &it.images), "sample {g}");
    }
}

#[test]
fn a_mixture_with_no_usable_record_is_an_error_naming_the_last_one() {
    let dir = tempfile::tempdir().unwrap();
    let jpg = red_jpeg();
    let path = vl_file(dir.path(), &[("cut.jpg", Some(jpg[..jpg.len() / 2].to_vec()))]);
    let mix = VlMixture::open(&entry(path), 0, 32).unwrap();
    let err = mix.item(0).err().unwrap().to_string();
    assert!(
        err.contains("no usable record") && err.contains("cut.jpg"),
        "{err}"
    );
    assert_eq!(mix.skipped().len(), 1);
}
