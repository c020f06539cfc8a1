//! Checkpoint folders: a crash mid-save (simulated by a leftover temporary folder and by a writer that fails)
//! never hides or damages the previous checkpoint; keep-last-N prunes; re-saving a step replaces it.

use std::io;

use bridgevla_train::checkpoint::CheckpointDir;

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
