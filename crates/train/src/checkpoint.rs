//! Checkpoint folders that survive crashes: each is written into a temporary folder, every file is fsynced,
//! a manifest of every file's size and CRC-32 is written last and fsynced, and only then is the folder
//! renamed to `step_<N>` (a rename is atomic), so a `kill -9` at any moment leaves every `step_*` folder
//! complete. Folders that go away (pruning beyond `keep_last`, a step saved again) are first renamed to a
//! temporary name, so a kill while deleting never leaves half a `step_*` behind; stale temporary folders are
//! removed on the next save.
//!
//! What the rename cannot guard against (a disk that fills up under a copy, a copy cut short, bit rot) the
//! manifest catches: [`verify`] checks every listed file's size and checksum and names the one that fails,
//! and [`CheckpointDir::latest_verified`] walks back to the newest checkpoint that verifies. A folder without
//! a manifest (written before manifests existed) is accepted as [`Verified::Unverified`], for the caller to
//! warn about.
//!
//! ```
//! use bridgevla_train::checkpoint::{CheckpointDir, Verified, verify};
//! let root = std::env::temp_dir().join(format!("ckpt-doc-{}", std::process::id()));
//! let ckpts = CheckpointDir::new(&root, 2);
//! for step in [10, 20, 30] {
//!     ckpts.save(step, |dir| std::fs::write(dir.join("weights.bin"), [step as u8]))?;
//! }
//! let (step, path) = ckpts.latest()?.unwrap();
//! assert_eq!(step, 30);
//! assert_eq!(std::fs::read(path.join("weights.bin"))?, vec![30]);
//! assert_eq!(ckpts.list()?.iter().map(|c| c.0).collect::<Vec<_>>(), vec![20, 30]); // keep_last = 2
//! assert_eq!(verify(&path).unwrap(), Verified::Manifest { files: 1 });
//! std::fs::write(path.join("weights.bin"), [31u8])?; // same size, other bytes
//! assert!(verify(&path).unwrap_err().to_string().contains("weights.bin: CRC-32"));
//! # std::fs::remove_dir_all(&root)?;
//! # Ok::<(), std::io::Error>(())
//! ```

use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

const PREFIX: &str = "step_";
const TMP_PREFIX: &str = ".tmp-step_";
/// The manifest inside every checkpoint folder.
pub const MANIFEST: &str = "manifest.json";
/// Test hook (see [`pause_point`]): `STEP:PHASE` stops a save of that step at that phase until killed.
pub const PAUSE_ENV: &str = "BRIDGEVLA_TEST_PAUSE_SAVE";

/// Why a checkpoint folder does not verify; each names the file.
#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    #[error("{}: {message}", path.display())]
    Manifest { path: PathBuf, message: String },
    #[error("{}: listed in the manifest but missing", path.display())]
    Missing { path: PathBuf },
    #[error("{}: {got} bytes, the manifest says {expected} (truncated or cut short)", path.display())]
    Size { path: PathBuf, expected: u64, got: u64 },
    #[error("{}: CRC-32 {got:08x}, the manifest says {expected:08x} (corrupt)", path.display())]
    Checksum { path: PathBuf, expected: u32, got: u32 },
}

/// What [`verify`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verified {
    /// Every file the manifest lists has its size and checksum.
    Manifest { files: usize },
    /// No manifest: an older checkpoint, accepted without a check.
    Unverified,
}

/// One file of a manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Entry {
    /// Relative to the checkpoint folder, `/`-separated.
    path: String,
    bytes: u64,
    crc32: u32,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Manifest {
    format: u32,
    files: Vec<Entry>,
}

/// What [`CheckpointDir::latest_verified`] found: the newest checkpoint that verifies (and how), and the
/// newer ones it passed over.
#[derive(Debug)]
pub struct Search {
    pub found: Option<(u64, PathBuf, Verified)>,
    pub rejected: Vec<Rejected>,
}

/// A checkpoint passed over by [`CheckpointDir::latest_verified`], and why.
#[derive(Debug)]
pub struct Rejected {
    pub step: u64,
    pub path: PathBuf,
    pub error: CheckpointError,
}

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

/// Size and CRC-32 of a file, read in 1 MiB pieces.
fn crc_of(path: &Path) -> io::Result<(u64, u32)> {
    let mut file = File::open(path)?;
    let mut hasher = crc32fast::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        bytes += n as u64;
    }
    Ok((bytes, hasher.finalize()))
}

/// Every file under `dir` but the manifest, as sorted `/`-separated relative paths.
fn files_under(dir: &Path, rel: &str, out: &mut Vec<String>) -> io::Result<()> {
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let rel_name = if rel.is_empty() {
            name
        } else {
            format!("{rel}/{name}")
        };
        if entry.file_type()?.is_dir() {
            files_under(&entry.path(), &rel_name, out)?;
        } else if rel_name != MANIFEST {
            out.push(rel_name);
        }
    }
    out.sort();
    Ok(())
}

/// Seals a checkpoint folder written outside [`CheckpointDir::save`] (`bridgevla init`): fsyncs its files,
/// then writes and fsyncs the manifest of every file in it, so that loading can [`verify`] it.
pub fn seal(dir: &Path) -> io::Result<()> {
    fsync_tree(dir)?;
    write_manifest(dir)
}

/// Writes the manifest of every file in `dir` and fsyncs it.
fn write_manifest(dir: &Path) -> io::Result<()> {
    let mut names = Vec::new();
    files_under(dir, "", &mut names)?;
    let files = names
        .into_iter()
        .map(|path| {
            let (bytes, crc32) = crc_of(&dir.join(&path))?;
            Ok(Entry { path, bytes, crc32 })
        })
        .collect::<io::Result<Vec<_>>>()?;
    let text = serde_json::to_string_pretty(&Manifest { format: 1, files }).map_err(io::Error::other)?;
    let path = dir.join(MANIFEST);
    let mut f = File::create(&path)?;
    f.write_all(text.as_bytes())?;
    f.sync_all()?;
    fsync_dir(dir)
}

/// Checks every file the manifest of checkpoint folder `dir` lists: present, of its size, of its checksum.
pub fn verify(dir: &Path) -> Result<Verified, CheckpointError> {
    let path = dir.join(MANIFEST);
    let text = match fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Verified::Unverified),
        Err(source) => return Err(CheckpointError::Io { path, source }),
    };
    let manifest: Manifest = serde_json::from_str(&text).map_err(|e| CheckpointError::Manifest {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if manifest.format != 1 {
        return Err(CheckpointError::Manifest {
            path,
            message: format!("format {}, this bridgevla reads format 1", manifest.format),
        });
    }
    for e in &manifest.files {
        if e.path.split('/').any(|c| c.is_empty() || c == "..") {
            return Err(CheckpointError::Manifest {
                path,
                message: format!("{:?} is not a path inside the checkpoint", e.path),
            });
        }
        let file = dir.join(&e.path);
        let (bytes, crc32) = match crc_of(&file) {
            Ok(v) => v,
            Err(err) if err.kind() == io::ErrorKind::NotFound => {
                return Err(CheckpointError::Missing { path: file });
            }
            Err(source) => return Err(CheckpointError::Io { path: file, source }),
        };
        if bytes != e.bytes {
            return Err(CheckpointError::Size {
                path: file,
                expected: e.bytes,
                got: bytes,
            });
        }
        if crc32 != e.crc32 {
            return Err(CheckpointError::Checksum {
                path: file,
                expected: e.crc32,
                got: crc32,
            });
        }
    }
    Ok(Verified::Manifest {
        files: manifest.files.len(),
    })
}

/// Test hook for crash tests: when [`PAUSE_ENV`] is `STEP:PHASE` and this is the save of `step` at `phase`,
/// says so on stderr and waits to be killed, so that a `kill -9` lands exactly there. Phases, in order:
/// `files` (half of the files written, see the trainer), `manifest` (files fsynced, no manifest yet),
/// `rename` (manifest written, folder not yet renamed), `prune` (renamed, older ones not yet pruned).
pub fn pause_point(step: u64, phase: &str) {
    let Ok(want) = std::env::var(PAUSE_ENV) else {
        return;
    };
    if want == format!("{step}:{phase}") {
        eprintln!("{PAUSE_ENV}: paused at {phase} of step {step}");
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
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

    /// Writes a checkpoint: `write` fills the temporary folder it is given; the manifest comes last.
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
        pause_point(step, "manifest");
        // Only files that are already on disk are listed, so a manifest never vouches for unsynced bytes.
        write_manifest(&tmp)?;
        pause_point(step, "rename");
        let dest = self.path_of(step);
        if dest.exists() {
            // Re-saving a step (a resumed run passing the same point): the old copy goes first.
            self.discard(&dest)?;
        }
        fs::rename(&tmp, &dest)?;
        fsync_dir(&self.root)?;
        pause_point(step, "prune");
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

    /// The newest complete checkpoint (not verified; see [`CheckpointDir::latest_verified`]).
    pub fn latest(&self) -> io::Result<Option<(u64, PathBuf)>> {
        Ok(self.list()?.pop())
    }

    /// The newest checkpoint that [`verify`]s, with how it verified, and the newer ones passed over.
    pub fn latest_verified(&self) -> io::Result<Search> {
        let mut rejected = Vec::new();
        for (step, path) in self.list()?.into_iter().rev() {
            match verify(&path) {
                Ok(v) => {
                    return Ok(Search {
                        found: Some((step, path, v)),
                        rejected,
                    });
                }
                Err(error) => rejected.push(Rejected { step, path, error }),
            }
        }
        Ok(Search {
            found: None,
            rejected,
        })
    }

    /// Removes a checkpoint folder: renamed to a temporary name first (atomic), so that a crash while
    /// deleting leaves debris for the next save to clear, never a half-deleted `step_*`.
    fn discard(&self, path: &Path) -> io::Result<()> {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("step");
        let trash = self.root.join(format!(
            "{TMP_PREFIX}{}-discarded-{}",
            name.trim_start_matches(PREFIX),
            std::process::id()
        ));
        if trash.exists() {
            fs::remove_dir_all(&trash)?;
        }
        fs::rename(path, &trash)?;
        fsync_dir(&self.root)?;
        fs::remove_dir_all(&trash)
    }

    fn prune(&self) -> io::Result<()> {
        let all = self.list()?;
        let excess = all.len().saturating_sub(self.keep_last);
        for (_, path) in &all[..excess] {
            self.discard(path)?;
        }
        Ok(())
    }

    /// Folders a crashed save or delete left behind.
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
