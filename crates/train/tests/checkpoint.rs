//! Checkpoint folders: a crash mid-save (simulated by a leftover temporary folder and by a writer that fails)
//! never hides or damages the previous checkpoint; keep-last-N prunes; re-saving a step replaces it; the
//! manifest catches a truncated, corrupt or missing file and names it, and the newest checkpoint that
//! verifies is found past the ones that do not. (Real `kill -9`s: `crates/cli/tests/train_cli.rs`.)

use std::io;
use std::path::Path;

use bridgevla_train::checkpoint::{CheckpointDir, CheckpointError, MANIFEST, Search, Verified, verify};

/// A checkpoint with a file at the top and one in a subfolder.
fn two_files(d: &Path, step: u64) -> io::Result<()> {
    std::fs::write(d.join("model.safetensors"), vec![step as u8; 100])?;
    std::fs::create_dir_all(d.join("sub"))?;
    std::fs::write(d.join("sub/state.json"), format!("{{\"step\": {step}}}"))
}

#[test]
fn a_failed_save_leaves_the_last_checkpoint_intact() {
    let dir = tempfile::tempdir().unwrap();
    let ckpts = CheckpointDir::new(dir.path(), 3);
    ckpts.save(100, |d| std::fs::write(d.join("w"), b"100")).unwrap();
    let err = ckpts
        .save(200, |d| {
            std::fs::write(d.join("w"), b"half")?;
            Err(io::Error::other("disk full"))
        })
        .unwrap_err();
    assert_eq!(err.to_string(), "disk full");
    let (step, path) = ckpts.latest().unwrap().unwrap();
    assert_eq!(step, 100);
    assert_eq!(std::fs::read(path.join("w")).unwrap(), b"100");

    // The next save clears the debris of the failed one.
    ckpts.save(300, |d| std::fs::write(d.join("w"), b"300")).unwrap();
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(names.iter().all(|n| n.starts_with("step_")), "{names:?}");
    assert_eq!(
        ckpts.list().unwrap().iter().map(|c| c.0).collect::<Vec<_>>(),
        vec![100, 300]
    );
}

#[test]
fn resaving_a_step_replaces_it_and_pruning_keeps_the_newest() {
    let dir = tempfile::tempdir().unwrap();
    let ckpts = CheckpointDir::new(dir.path(), 2);
    ckpts.save(5, |d| std::fs::write(d.join("w"), b"old")).unwrap();
    ckpts.save(5, |d| std::fs::write(d.join("w"), b"new")).unwrap();
    assert_eq!(std::fs::read(ckpts.path_of(5).join("w")).unwrap(), b"new");
    for s in [6, 7, 8] {
        ckpts.save(s, |d| std::fs::write(d.join("w"), [s as u8])).unwrap();
    }
    assert_eq!(
        ckpts.list().unwrap().iter().map(|c| c.0).collect::<Vec<_>>(),
        vec![7, 8]
    );
    assert!(
        CheckpointDir::new(dir.path().join("absent"), 1)
            .latest()
            .unwrap()
            .is_none()
    );
}

#[test]
fn the_manifest_catches_and_names_a_truncated_corrupt_or_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let ckpts = CheckpointDir::new(dir.path(), 3);
    let c = ckpts.save(7, |d| two_files(d, 7)).unwrap();
    assert_eq!(verify(&c).unwrap(), Verified::Manifest { files: 2 });
    let model = c.join("model.safetensors");
    let good = std::fs::read(&model).unwrap();

    // A copy cut short.
    std::fs::write(&model, &good[..60]).unwrap();
    match verify(&c).unwrap_err() {
        CheckpointError::Size { path, expected, got } => {
            assert_eq!((path, expected, got), (model.clone(), 100, 60))
        }
        e => panic!("{e}"),
    }
    // Same size, one bit flipped.
    let mut bad = good.clone();
    bad[42] ^= 1;
    std::fs::write(&model, &bad).unwrap();
    let err = verify(&c).unwrap_err();
    assert!(
        matches!(err, CheckpointError::Checksum { ref path, .. } if *path == model),
        "{err}"
    );
    assert!(err.to_string().contains("model.safetensors: CRC-32"), "{err}");
    std::fs::write(&model, &good).unwrap();
    assert!(verify(&c).is_ok());

    // Files in subfolders are covered too.
    let state = c.join("sub/state.json");
    std::fs::remove_file(&state).unwrap();
    let err = verify(&c).unwrap_err();
    assert!(
        matches!(err, CheckpointError::Missing { ref path } if *path == state),
        "{err}"
    );

    // A manifest that is itself damaged is named as such.
    std::fs::write(c.join(MANIFEST), "{\"format\": 1, \"files\": [").unwrap();
    let err = verify(&c).unwrap_err().to_string();
    assert!(err.contains(MANIFEST), "{err}");

    // No manifest at all: a checkpoint from before manifests, accepted unverified.
    std::fs::remove_file(c.join(MANIFEST)).unwrap();
    assert_eq!(verify(&c).unwrap(), Verified::Unverified);
}

#[test]
fn the_newest_checkpoint_that_verifies_is_found_past_damaged_ones() {
    let dir = tempfile::tempdir().unwrap();
    let ckpts = CheckpointDir::new(dir.path(), 5);
    for s in [1, 2, 3, 4] {
        ckpts.save(s, |d| two_files(d, s)).unwrap();
    }
    let search = ckpts.latest_verified().unwrap();
    assert_eq!(search.found.map(|f| f.0), Some(4));
    assert!(search.rejected.is_empty());

    let truncate = |step: u64, file: &str| {
        let p = ckpts.path_of(step).join(file);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    };
    truncate(4, "model.safetensors");
    truncate(3, "sub/state.json");
    let Search { found, rejected } = ckpts.latest_verified().unwrap();
    let (step, path, verified) = found.unwrap();
    assert_eq!(
        (step, path, verified),
        (2, ckpts.path_of(2), Verified::Manifest { files: 2 })
    );
    let why: Vec<(u64, String)> = rejected.iter().map(|r| (r.step, r.error.to_string())).collect();
    assert_eq!(why.len(), 2, "{why:?}");
    assert_eq!(why[0].0, 4);
    assert!(
        why[0]
            .1
            .ends_with("model.safetensors: 50 bytes, the manifest says 100 (truncated or cut short)"),
        "{why:?}"
    );
    assert_eq!(why[1].0, 3);
    assert!(why[1].1.contains("sub/state.json"), "{why:?}");

    // Saving a damaged step again replaces it with a good copy.
    ckpts.save(4, |d| two_files(d, 4)).unwrap();
    assert_eq!(ckpts.latest_verified().unwrap().found.map(|f| f.0), Some(4));
    // Nothing but step folders is left behind (the replaced copy went through a temporary name).
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(names.iter().all(|n| n.starts_with("step_")), "{names:?}");
}
