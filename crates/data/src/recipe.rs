//! The data part of a training recipe: dataset entries of a mixture (SPEC §2, §6) as `serde`
//! structs. The training recipes embed [`DataEntry`]; `bridgevla stats --config FILE` reads a
//! [`DataRecipe`] (`action_hz`, `horizon`, `[[data]]`) or a chain of them (`[[stages]]`, each with
//! its own `[[stages.data]]`), and pools statistics over all of them.
//!
//! ```
//! use bridgevla_data::recipe::DataRecipe;
//! let r: DataRecipe = toml::from_str(r#"
//!     action_hz = 15.0
//!     horizon = 16
//!     [[data]]
//!     path = "data/human"
//!     weight = 2.0
//!     [[data]]
//!     path = "data/robot"
//!     supervise = ["wrist3d", "gripper"]
//!     wrist_views = "blank"
//! "#).unwrap();
//! assert_eq!(r.all_entries().len(), 2);
//! assert_eq!(r.data[1].supervise.unwrap().to_string(), "{wrist3d, gripper}");
//! ```

use std::path::{Path, PathBuf};

use bridgevla_actions::{ComponentSet, WristViews};
use serde::{Deserialize, Serialize};

use crate::episode::SourceKind;
use crate::error::{DataError, Result};

fn one() -> f64 {
    1.0
}

/// One dataset of a mixture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataEntry {
    /// A LeRobot folder, an EgoDex folder or `.hdf5`; relative paths are relative to the recipe file.
    pub path: PathBuf,
    /// Sampling weight within the stage (not used by statistics, which weigh by frames).
    #[serde(default = "one")]
    pub weight: f64,
    /// Overrides the source kind's supervised components.
    #[serde(default)]
    pub supervise: Option<ComponentSet>,
    /// Overrides the source kind's wrist views (`real` / `blank`).
    #[serde(default)]
    pub wrist_views: Option<WristViews>,
    /// A robot mapping file for LeRobot datasets not in the project's schema.
    #[serde(default)]
    pub mapping: Option<PathBuf>,
    /// Overrides the dataset's source kind.
    #[serde(default)]
    pub source_kind: Option<SourceKind>,
    /// EgoDex: estimate hand closure and supervise it as the gripper (opt-in, SPEC §2).
    #[serde(default)]
    pub hand_closure: bool,
}

impl DataEntry {
    /// A dataset at `path` with weight 1 and its source kind's defaults.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        DataEntry {
            path: path.into(),
            weight: 1.0,
            supervise: None,
            wrist_views: None,
            mapping: None,
            source_kind: None,
            hand_closure: false,
        }
    }
}

fn default_hz() -> f64 {
    15.0
}

/// A stage's data: rate, horizon and the mixture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataRecipe {
    #[serde(default = "default_hz")]
    pub action_hz: f64,
    #[serde(default)]
    pub horizon: Option<usize>,
    #[serde(default)]
    pub data: Vec<DataEntry>,
    /// A chain of stages whose data is pooled together (statistics cover the whole chain).
    #[serde(default)]
    pub stages: Vec<StageData>,
    /// Where the recipe reads its statistics (`bridgevla stats` writes them there by default).
    #[serde(default)]
    pub norm_stats: Option<PathBuf>,
}

/// One stage of a chain: its own mixture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageData {
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub data: Vec<DataEntry>,
}

impl DataRecipe {
    /// Reads a recipe file, keeping only its data part (other tables are ignored here), and
    /// resolves relative dataset paths against the file's folder.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        let value: toml::Table = toml::from_str(&text).map_err(|e| DataError::Toml {
            path: path.into(),
            message: e.to_string(),
        })?;
        let mut keep = toml::Table::new();
        for k in ["action_hz", "horizon", "data", "stages", "norm_stats"] {
            if let Some(v) = value.get(k) {
                keep.insert(k.into(), v.clone());
            }
        }
        let mut r: DataRecipe = keep.try_into().map_err(|e: toml::de::Error| DataError::Toml {
            path: path.into(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        if let Some(p) = r.norm_stats.as_mut()
            && p.is_relative()
        {
            *p = base.join(&*p);
        }
        for e in r
            .data
            .iter_mut()
            .chain(r.stages.iter_mut().flat_map(|s| s.data.iter_mut()))
        {
            for p in [Some(&mut e.path), e.mapping.as_mut()].into_iter().flatten() {
                if p.is_relative() {
                    *p = base.join(&*p);
                }
            }
        }
        Ok(r)
    }

    /// Every entry of the recipe and its stages, in order.
    pub fn all_entries(&self) -> Vec<&DataEntry> {
        self.data
            .iter()
            .chain(self.stages.iter().flat_map(|s| s.data.iter()))
            .collect()
    }
}
