//! The output folder of `quickstart` and `study`, which mirrors the repository: `recipes/sim/*.toml` (the
//! committed recipes), `data/sim/<dataset>`, `runs/sim/<run>` (with `runs/sim/norm_stats.json`),
//! `eval/<run>`, `alignment/<run>`, and `results.json` + `report.md` at the top.
//!
//! Every phase is skipped when its output is complete, so a second invocation with the same folder
//! resumes instead of starting over. A dataset is complete when its `.done` marker exists (written last);
//! a training run when its last checkpoint does (the trainer resumes); an evaluation or alignment when its
//! cached JSON does.
//!
//! ```
//! use std::path::Path;
//! use bridgevla_pipeline::folder::{OutputFolder, done_marker};
//! let out = OutputFolder::new(Path::new("out/qs"));
//! assert_eq!(out.run("stage2_cotrain"), Path::new("out/qs/runs/sim/stage2_cotrain"));
//! assert_eq!(done_marker(&out.dataset("human_wild")), Path::new("out/qs/data/sim/human_wild.done"));
//! ```

use std::path::{Path, PathBuf};

use crate::error::{PipelineError, Result};

/// Paths inside one output folder.
#[derive(Debug, Clone)]
pub struct OutputFolder {
    root: PathBuf,
}

impl OutputFolder {
    pub fn new(root: &Path) -> Self {
        OutputFolder {
            root: root.to_path_buf(),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `recipes/sim`: the committed recipes, which the runs are trained from.
    pub fn recipes(&self) -> PathBuf {
        self.root.join("recipes/sim")
    }

    /// `data/sim/<name>`: a collected dataset (the recipes name them).
    pub fn dataset(&self, name: &str) -> PathBuf {
        self.root.join("data/sim").join(name)
    }

    /// `runs/sim/norm_stats.json`: statistics pooled over every dataset (the recipes name it).
    pub fn stats(&self) -> PathBuf {
        self.root.join("runs/sim/norm_stats.json")
    }

    /// `runs/sim/<name>`: a training run's folder (checkpoints, metrics, `loss.png`).
    pub fn run(&self, name: &str) -> PathBuf {
        self.root.join("runs/sim").join(name)
    }

    /// `eval/<name>`: a run's closed-loop evaluation (`report.json`, `results.json`, `results.md`, strips).
    pub fn eval(&self, name: &str) -> PathBuf {
        self.root.join("eval").join(name)
    }

    /// `alignment/<name>`: a run's projected wrist3d and eef6d (`alignment.json` and the images).
    pub fn alignment(&self, name: &str) -> PathBuf {
        self.root.join("alignment").join(name)
    }

    pub fn results(&self) -> PathBuf {
        self.root.join("results.json")
    }

    pub fn report(&self) -> PathBuf {
        self.root.join("report.md")
    }
}

/// Marks a phase's output complete (`<path>.done`); a phase without its marker is redone from scratch.
pub fn done_marker(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".done");
    path.with_file_name(name)
}

/// Removes what an interrupted phase left at `path`, if anything.
pub(crate) fn clear(path: &Path) -> Result<()> {
    if path.exists() {
        std::fs::remove_dir_all(path).map_err(PipelineError::io("clearing", path))?;
    }
    Ok(())
}

pub(crate) fn write(path: &Path, contents: impl AsRef<[u8]>) -> Result<()> {
    std::fs::write(path, contents).map_err(PipelineError::io("writing", path))
}

pub(crate) fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(PipelineError::io("reading", path))
}

/// The names of the `.png` files in `dir`, sorted (`None`: no such folder).
pub(crate) fn pngs(dir: &Path) -> Option<Vec<String>> {
    let mut files: Vec<String> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".png"))
        .collect();
    files.sort();
    Some(files)
}
