//! Checkpoint folders that survive crashes: each is written into a temporary folder, every file and the
//! folder are fsynced, and only then is it renamed to `step_<N>` (a rename is atomic), so a `step_*` folder is
//! always complete and a `kill -9` at any moment leaves the previous checkpoint intact. Older checkpoints
//! beyond `keep_last` are removed after a new one lands; stale temporary folders are removed on the next
//! save.
//!
//! ```
//! use bridgevla_train::checkpoint::CheckpointDir;
//! let root = std::env::temp_dir().join(format!("ckpt-doc-{}", std::process::id()));
//! let ckpts = CheckpointDir::new(&root, 2);
//! for step in [10, 20, 30] {
//!     ckpts.save(step, |dir| std::fs::write(dir.join("weights.bin"), [step as u8]))?;
//! }
//! let (step, path) = ckpts.latest()?.unwrap();
//! assert_eq!(step, 30);
//! assert_eq!(std::fs::read(path.join("weights.bin"))?, vec![30]);
//! assert_eq!(ckpts.list()?.iter().map(|c| c.0).collect::<Vec<_>>(), vec![20, 30]); // keep_last = 2
//! # std::fs::remove_dir_all(&root)?;
//! # Ok::<(), std::io::Error>(())
//! ```

use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};

const PREFIX: &str = "step_";
const TMP_PREFIX: &str = ".tmp-step_";

/// A folder of checkpoints `step_<N>/`.
#[derive(Debug, Clone)]
pub struct CheckpointDir {
    root: PathBuf,
    keep_last: usize,
}

fn fsync_dir(path: &Path) -> io::Result<()> {
    File::open(path)?.sync_all()
}

fn fsync_tree(path: &Path) -> io::Result<()> {
    for entry in fs::read_dir(path)? {
        let entry = entry?;
        if entry.file_type()?.is_dir() {
            fsync_tree(&entry.path())?;
        } else {
            File::open(entry.path())?.sync_all()?;
        }
    }
    fsync_dir(path)
}

impl CheckpointDir {
    pub fn new(root: impl Into<PathBuf>, keep_last: usize) -> Self {
        CheckpointDir {
            root: root.into(),
            keep_last: keep_last.max(1),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn path_of(&self, step: u64) -> PathBuf {
        self.root.join(format!("{PREFIX}{step:09}"))
    }

    /// Writes a checkpoint: `write` fills the temporary folder it is given.
    pub fn save(&self, step: u64, write: impl FnOnce(&Path) -> io::Result<()>) -> io::Result<PathBuf> {
        fs::create_dir_all(&self.root)?;
        self.remove_stale_temporaries()?;
        let tmp = self
            .root
            .join(format!("{TMP_PREFIX}{step:09}-{}", std::process::id()));
        if tmp.exists() {
            fs::remove_dir_all(&tmp)?;
        }
        fs::create_dir_all(&tmp)?;
        write(&tmp)?;
        fsync_tree(&tmp)?;
        let dest = self.path_of(step);
        if dest.exists() {
            // Re-saving a step (a resumed run passing the same point): the old copy goes first.
            fs::remove_dir_all(&dest)?;
        }
        fs::rename(&tmp, &dest)?;
        fsync_dir(&self.root)?;
        self.prune()?;
        Ok(dest)
    }

    /// Complete checkpoints, oldest first.
    pub fn list(&self) -> io::Result<Vec<(u64, PathBuf)>> {
        let mut out = Vec::new();
        let entries = match fs::read_dir(&self.root) {
            Ok(e) => e,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(out),
            Err(e) => return Err(e),
        };
        for entry in entries {
            let entry = entry?;
            let name = entry.file_name();
            let Some(step) = name
                .to_str()
                .and_then(|n| n.strip_prefix(PREFIX))
                .and_then(|s| s.parse().ok())
            else {
                continue;
            };
            if entry.file_type()?.is_dir() {
                out.push((step, entry.path()));
            }
        }
        out.sort();
        Ok(out)
    }

    /// The newest complete checkpoint.
    pub fn latest(&self) -> io::Result<Option<(u64, PathBuf)>> {
        Ok(self.list()?.pop())
    }

    fn prune(&self) -> io::Result<()> {
        let all = self.list()?;
        let excess = all.len().saturating_sub(self.keep_last);
        for (_, path) in &all[..excess] {
            fs::remove_dir_all(path)?;
        }
        Ok(())
    }

    /// Folders a crashed save left behind.
    fn remove_stale_temporaries(&self) -> io::Result<()> {
        for entry in fs::read_dir(&self.root)? {
            let entry = entry?;
            if entry
                .file_name()
                .to_str()
                .is_some_and(|n| n.starts_with(TMP_PREFIX))
            {
                fs::remove_dir_all(entry.path())?;
            }
        }
        Ok(())
    }
}
