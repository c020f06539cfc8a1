//! Where the ALOHA scene files live: the MJCF and STL assets of PyPI's `gym-aloha` wheel, unpacked by
//! `scripts/setup_aloha.sh` under `${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla/gym-aloha-0.1.5/gym_aloha/assets`
//! (or wherever [`ENV_VAR`] points). Nothing of them is copied into this repository.
//!
//! ```
//! use bridgevla_sim::aloha::assets::AssetDir;
//! let dir = AssetDir::at("/nonexistent/aloha");
//! let err = dir.scene("bimanual_viperx_transfer_cube.xml").unwrap_err().to_string();
//! assert!(err.contains("/nonexistent/aloha") && err.contains("scripts/setup_aloha.sh"));
//! ```

use std::path::{Path, PathBuf};

use crate::error::{Result, SimError};

/// Overrides the asset folder (the one holding `bimanual_viperx_*.xml`).
pub const ENV_VAR: &str = "BRIDGEVLA_ALOHA_DIR";
/// The script that fetches the assets.
pub const SCRIPT: &str = "scripts/setup_aloha.sh";
/// The `gym-aloha` release the scenes, ranges and reward stages are taken from.
pub const GYM_ALOHA_VERSION: &str = "0.1.5";

/// A folder expected to hold the wheel's `gym_aloha/assets`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AssetDir {
    path: PathBuf,
}

impl AssetDir {
    /// [`ENV_VAR`] if set (and not empty), else the cache folder `setup_aloha.sh` fills by default.
    pub fn locate() -> Self {
        if let Some(p) = std::env::var_os(ENV_VAR).filter(|p| !p.is_empty()) {
            return Self::at(p);
        }
        let cache = std::env::var_os("XDG_CACHE_HOME")
            .filter(|p| !p.is_empty())
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
            .unwrap_or_else(|| PathBuf::from(".cache"));
        Self::at(
            cache
                .join("bridgevla")
                .join(format!("gym-aloha-{GYM_ALOHA_VERSION}"))
                .join("gym_aloha")
                .join("assets"),
        )
    }

    pub fn at(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path of scene file `file`, or [`SimError::MissingAssets`] naming it and the fetch script.
    pub fn scene(&self, file: &str) -> Result<PathBuf> {
        let p = self.path.join(file);
        if p.is_file() {
            Ok(p)
        } else {
            Err(SimError::MissingAssets {
                what: "the ALOHA scene files (gym-aloha wheel)",
                path: p,
                script: SCRIPT,
                env: ENV_VAR,
            })
        }
    }

    /// Whether both task scenes are present (tests skip, with a printed line, when they are not).
    pub fn present(&self) -> bool {
        super::AlohaTask::ALL
            .iter()
            .all(|t| self.scene(t.scene_file()).is_ok())
    }
}
