//! The three action components of SPEC §2 and sets of them.
//!
//! | component | dim per step | layout |
//! | --- | --- | --- |
//! | `wrist3d` | 6 | left xyz, right xyz (head-camera frame at t) |
//! | `eef6d` | 12 | left x y z roll pitch yaw, right x y z roll pitch yaw |
//! | `gripper` | 2 | left, right (1 = closed) |
//!
//! ```
//! use bridgevla_actions::{Component, ComponentSet};
//! let set: ComponentSet = [Component::Gripper, Component::Eef6d].into_iter().collect();
//! assert_eq!(set.iter().collect::<Vec<_>>(), vec![Component::Eef6d, Component::Gripper]);
//! assert_eq!(set.to_string(), "{eef6d, gripper}");
//! assert_eq!(Component::Eef6d.dim(), 12);
//! ```

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::ActionError;

/// One action component. The declaration order is the suffix order `wrist3d → eef6d → gripper`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Component {
    Wrist3d,
    Eef6d,
    Gripper,
}

impl Component {
    /// All components in suffix order.
    pub const ALL: [Component; 3] = [Component::Wrist3d, Component::Eef6d, Component::Gripper];

    /// Values per step (both arms).
    pub const fn dim(self) -> usize {
        match self {
            Component::Wrist3d => 6,
            Component::Eef6d => 12,
            Component::Gripper => 2,
        }
    }

    /// The name used in configs, `norm_stats.json` and the CLI.
    pub const fn name(self) -> &'static str {
        match self {
            Component::Wrist3d => "wrist3d",
            Component::Eef6d => "eef6d",
            Component::Gripper => "gripper",
        }
    }

    /// Position in the suffix order (0, 1, 2).
    pub const fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Component {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Component {
    type Err = ActionError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Component::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| ActionError::UnknownComponent(s.to_string()))
    }
}

/// A set of components, iterated in suffix order. Serialized as a list of names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ComponentSet(u8);

impl ComponentSet {
    pub const EMPTY: ComponentSet = ComponentSet(0);
    pub const ALL: ComponentSet = ComponentSet(0b111);

    pub const fn single(c: Component) -> Self {
        ComponentSet(1 << c.index())
    }
    pub const fn with(self, c: Component) -> Self {
        ComponentSet(self.0 | (1 << c.index()))
    }
    pub const fn without(self, c: Component) -> Self {
        ComponentSet(self.0 & !(1 << c.index()))
    }
    pub const fn contains(self, c: Component) -> bool {
        self.0 & (1 << c.index()) != 0
    }
    pub const fn intersect(self, other: ComponentSet) -> Self {
        ComponentSet(self.0 & other.0)
    }
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
    pub const fn len(self) -> usize {
        self.0.count_ones() as usize
    }
    pub fn iter(self) -> impl Iterator<Item = Component> {
        Component::ALL.into_iter().filter(move |&c| self.contains(c))
    }
}

impl FromIterator<Component> for ComponentSet {
    fn from_iter<I: IntoIterator<Item = Component>>(iter: I) -> Self {
        iter.into_iter().fold(ComponentSet::EMPTY, ComponentSet::with)
    }
}

impl fmt::Display for ComponentSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = self.iter().map(Component::name).collect();
        write!(f, "{{{}}}", names.join(", "))
    }
}

impl Serialize for ComponentSet {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.iter())
    }
}

impl<'de> Deserialize<'de> for ComponentSet {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Vec::<Component>::deserialize(d)?.into_iter().collect())
    }
}
