//! The benchmark's tasks: the paper's 15 (Experiments section, grouped microwave / drawer / mug-cup /
//! other) plus the generic robot family "put {object} into {container}".
//!
//! Each task provides, for a seed:
//! - [`Setup`]: a [`Layout`] (fixtures, objects, distractors, head pose) and the instruction;
//! - a scripted expert [`Plan`] (via-points interpolated to [`crate::physics::FRAME_HZ`] frames, the acting
//!   effector's pose and gripper per frame), computed from the initial state;
//! - [`score`]: the paper-style progress score of the current state in {0, 0.25, 0.5, 0.75, 1}; each stage
//!   implies the earlier ones, so the score rises monotonically along a successful expert run, and success
//!   is a score of 1 at the end of an episode.
//!
//! ```
//! use bridgevla_sim::tasks::TaskKind;
//! let t: TaskKind = "open_microwave".parse().unwrap();
//! assert_eq!(t.instruction_template(), "open the microwave door");
//! assert_eq!(TaskKind::PAPER.len(), 15);
//! ```

mod articulated;
mod catalog;
pub(crate) mod heldout;
mod pick_place;
mod plan;
mod tabletop;

use std::str::FromStr;

use nalgebra::Isometry3;

pub use catalog::{CONTAINERS, OBJECTS};
pub use plan::{Plan, PlanBuilder, PlanFrame};

use crate::error::SimError;
use crate::physics::Sim;
use crate::rng::SimRng;
use crate::scene::{Embodiment, Layout, default_head};

/// Task groups of the paper's results table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Group {
    Microwave,
    Drawer,
    MugCup,
    Other,
    PickPlace,
}

impl Group {
    pub fn as_str(self) -> &'static str {
        match self {
            Group::Microwave => "microwave",
            Group::Drawer => "drawer",
            Group::MugCup => "mug/cup",
            Group::Other => "other",
            Group::PickPlace => "pick_place",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TaskKind {
    OpenMicrowave,
    CloseMicrowave,
    BowlOutOfMicrowave,
    BowlIntoMicrowave,
    WipeLeftToRight,
    WipeRightToLeft,
    OpenDrawer,
    CloseDrawer,
    HangLeftMug,
    HangRightMug,
    StackLeftCup,
    StackRightCup,
    InsertStraw,
    ToastToPlate,
    UnplugCharger,
    /// "put {object} into {container}" over the object catalog.
    PickPlace,
}

impl TaskKind {
    /// The paper's 15 evaluation tasks, in its order.
    pub const PAPER: [TaskKind; 15] = [
        TaskKind::OpenMicrowave,
        TaskKind::CloseMicrowave,
        TaskKind::BowlOutOfMicrowave,
        TaskKind::BowlIntoMicrowave,
        TaskKind::WipeLeftToRight,
        TaskKind::WipeRightToLeft,
        TaskKind::OpenDrawer,
        TaskKind::CloseDrawer,
        TaskKind::HangLeftMug,
        TaskKind::HangRightMug,
        TaskKind::StackLeftCup,
        TaskKind::StackRightCup,
        TaskKind::InsertStraw,
        TaskKind::ToastToPlate,
        TaskKind::UnplugCharger,
    ];

    pub const ALL: [TaskKind; 16] = {
        let mut a = [TaskKind::PickPlace; 16];
        let mut i = 0;
        while i < 15 {
            a[i] = Self::PAPER[i];
            i += 1;
        }
        a
    };

    pub fn name(self) -> &'static str {
        match self {
            TaskKind::OpenMicrowave => "open_microwave",
            TaskKind::CloseMicrowave => "close_microwave",
            TaskKind::BowlOutOfMicrowave => "bowl_out_of_microwave",
            TaskKind::BowlIntoMicrowave => "bowl_into_microwave",
            TaskKind::WipeLeftToRight => "wipe_left_to_right",
            TaskKind::WipeRightToLeft => "wipe_right_to_left",
            TaskKind::OpenDrawer => "open_drawer",
            TaskKind::CloseDrawer => "close_drawer",
            TaskKind::HangLeftMug => "hang_left_mug",
            TaskKind::HangRightMug => "hang_right_mug",
            TaskKind::StackLeftCup => "stack_left_cup",
            TaskKind::StackRightCup => "stack_right_cup",
            TaskKind::InsertStraw => "insert_straw",
            TaskKind::ToastToPlate => "toast_to_plate",
            TaskKind::UnplugCharger => "unplug_charger",
            TaskKind::PickPlace => "pick_place",
        }
    }

    /// The instruction (the pick-and-place family fills in its object and container per episode).
    pub fn instruction_template(self) -> &'static str {
        match self {
            TaskKind::OpenMicrowave => "open the microwave door",
            TaskKind::CloseMicrowave => "close the microwave door",
            TaskKind::BowlOutOfMicrowave => "take the bowl out of the microwave",
            TaskKind::BowlIntoMicrowave => "place the bowl into the microwave",
            TaskKind::WipeLeftToRight => "wipe the microwave top from left to right",
            TaskKind::WipeRightToLeft => "wipe the microwave top from right to left",
            TaskKind::OpenDrawer => "open the drawer",
            TaskKind::CloseDrawer => "close the drawer",
            TaskKind::HangLeftMug => "hang the left mug on the mug holder",
            TaskKind::HangRightMug => "hang the right mug on the mug holder",
            TaskKind::StackLeftCup => "stack the left cup onto the other cup",
            TaskKind::StackRightCup => "stack the right cup onto the other cup",
            TaskKind::InsertStraw => "insert the straw into the cup",
            TaskKind::ToastToPlate => "take the toast from the toaster and set it on a plate",
            TaskKind::UnplugCharger => "unplug the charger",
            TaskKind::PickPlace => "put {object} into {container}",
        }
    }

    pub fn group(self) -> Group {
        use TaskKind::*;
        match self {
            OpenMicrowave | CloseMicrowave | BowlOutOfMicrowave | BowlIntoMicrowave | WipeLeftToRight
            | WipeRightToLeft => Group::Microwave,
            OpenDrawer | CloseDrawer => Group::Drawer,
            HangLeftMug | HangRightMug | StackLeftCup | StackRightCup => Group::MugCup,
            InsertStraw | ToastToPlate | UnplugCharger => Group::Other,
            PickPlace => Group::PickPlace,
        }
    }

    /// Frames an evaluation rollout may take (about twice the expert's length).
    pub fn max_frames(self) -> usize {
        match self.group() {
            Group::Drawer => 200,
            _ => 330,
        }
    }

    /// Parses a comma-separated list; `paper` is the 15 paper tasks, `all` adds pick-and-place.
    pub fn parse_list(s: &str) -> Result<Vec<TaskKind>, SimError> {
        let mut out = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "paper" => out.extend(Self::PAPER),
                "all" => out.extend(Self::ALL),
                _ => out.push(part.parse()?),
            }
        }
        Ok(out)
    }
}

impl FromStr for TaskKind {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        TaskKind::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| SimError::UnknownTask {
                name: s.to_string(),
                known: TaskKind::ALL.map(|t| t.name()).join(", "),
            })
    }
}

impl std::fmt::Display for TaskKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which layout to build. Collection draws a fresh layout and head pose per seed (`Train`); evaluation
/// draws one per trial from the same distribution on a stream disjoint from every training seed's
/// (`Heldout`, see `heldout.rs`), or uses one of the paper's two fixed scenes per task (`Eval`: two
/// distractors, the head static at its nominal pose).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LayoutMode {
    Train {
        seed: u64,
    },
    /// The paper protocol's fixed scene 0 or 1.
    Eval {
        scene: u8,
    },
    /// Trial `trial` of the held-out evaluation layouts drawn with layout seed `seed`.
    Heldout {
        seed: u64,
        trial: u64,
    },
}

impl LayoutMode {
    /// The layout's generator and the raw state it started from (to count its draws).
    fn rng(self, task: TaskKind) -> (SimRng, u64) {
        let start = match self {
            LayoutMode::Train { seed } => SimRng::new(seed).fork_state(heldout::train_salt(task)),
            // Evaluation scenes come from seeds no collection run uses by default (collection seeds are
            // small integers), so they are held out like the paper's.
            LayoutMode::Eval { scene } => {
                SimRng::new(0xE7A1_0000 + scene as u64).fork_state(task as u64 + 101)
            }
            LayoutMode::Heldout { seed, trial } => heldout::start_state(seed, trial, task),
        };
        (SimRng::from_fork_state(start), start)
    }
}

/// One instantiated episode of a task.
#[derive(Debug, Clone)]
pub struct Setup {
    pub task: TaskKind,
    pub layout: Layout,
    pub instruction: String,
    /// The acting effector (0 = left, 1 = right).
    pub side: usize,
    /// Index of the manipulated object in `layout.objects` (usize::MAX for articulated tasks).
    pub object: usize,
    /// A second object involved (the other cup), or usize::MAX.
    pub other: usize,
    /// Where the object goes (task-specific: container centre, plate centre, place spot), world frame.
    pub goal: [f64; 3],
    /// Task-specific goal extent (container inner half sizes, target joint value, ...).
    pub extent: [f64; 3],
}

impl Setup {
    pub fn new(task: TaskKind, embodiment: Embodiment, mode: LayoutMode) -> Setup {
        let (mut rng, start) = mode.rng(task);
        let mut layout = Layout::empty(embodiment);
        // Held-out layouts come from the training distribution: only their generator differs.
        let varied = matches!(mode, LayoutMode::Train { .. } | LayoutMode::Heldout { .. });
        if varied {
            // The paper varies the robot's height and position during collection.
            let off = [
                rng.uniform(-0.05, 0.05),
                rng.uniform(-0.06, 0.06),
                rng.uniform(-0.06, 0.06),
            ];
            layout.head = default_head(off, rng.uniform(-0.05, 0.05));
        }
        let mut setup = Setup {
            task,
            layout,
            instruction: task.instruction_template().to_string(),
            side: 0,
            object: usize::MAX,
            other: usize::MAX,
            goal: [0.0; 3],
            extent: [0.0; 3],
        };
        let mut placer = catalog::Placer::default();
        use TaskKind::*;
        match task {
            OpenMicrowave | CloseMicrowave | BowlOutOfMicrowave | BowlIntoMicrowave | WipeLeftToRight
            | WipeRightToLeft | OpenDrawer | CloseDrawer => {
                articulated::setup(&mut setup, &mut rng, &mut placer)
            }
            HangLeftMug | HangRightMug | StackLeftCup | StackRightCup | InsertStraw | ToastToPlate
            | UnplugCharger => tabletop::setup(&mut setup, &mut rng, &mut placer),
            PickPlace => pick_place::setup(&mut setup, &mut rng, &mut placer),
        }
        let n = if varied { rng.below(3) } else { 2 };
        catalog::add_distractors(&mut setup, &mut rng, &mut placer, n);
        // The held-out stream's disjointness from training is proven for layouts of at most this many draws.
        debug_assert!(
            rng.draws_since(start) <= heldout::MAX_DRAWS,
            "{task} layout took {} draws",
            rng.draws_since(start)
        );
        setup
    }

    /// The expert's plan from the current (initial) state of `sim`.
    pub fn plan(&self, sim: &Sim) -> Plan {
        use TaskKind::*;
        match self.task {
            OpenMicrowave | CloseMicrowave | BowlOutOfMicrowave | BowlIntoMicrowave | WipeLeftToRight
            | WipeRightToLeft | OpenDrawer | CloseDrawer => articulated::plan(self, sim),
            HangLeftMug | HangRightMug | StackLeftCup | StackRightCup | InsertStraw | ToastToPlate
            | UnplugCharger => tabletop::plan(self, sim),
            PickPlace => pick_place::plan(self, sim),
        }
    }

    /// Progress score of the current state, in {0, 0.25, 0.5, 0.75, 1}.
    pub fn score(&self, sim: &Sim) -> f64 {
        use TaskKind::*;
        match self.task {
            OpenMicrowave | CloseMicrowave | BowlOutOfMicrowave | BowlIntoMicrowave | WipeLeftToRight
            | WipeRightToLeft | OpenDrawer | CloseDrawer => articulated::score(self, sim),
            HangLeftMug | HangRightMug | StackLeftCup | StackRightCup | InsertStraw | ToastToPlate
            | UnplugCharger => tabletop::score(self, sim),
            PickPlace => pick_place::score(self, sim),
        }
    }

    pub fn success(&self, sim: &Sim) -> bool {
        self.score(sim) >= 1.0
    }

    /// Initial pose of the manipulated object.
    pub fn object_pose0(&self) -> Option<Isometry3<f64>> {
        self.layout.objects.get(self.object).map(|o| o.pose)
    }
}

/// Stage helper: the highest stage whose condition holds, where conditions are listed lowest first and
/// each is expected to imply the previous ones.
pub(crate) fn stages(conds: &[bool]) -> f64 {
    let n = conds.len() as f64;
    match conds.iter().rposition(|&c| c) {
        Some(i) => (i + 1) as f64 / n,
        None => 0.0,
    }
}
