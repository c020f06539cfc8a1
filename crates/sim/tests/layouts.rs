//! Evaluation layouts without physics: the paper protocol's two fixed scenes per task are exactly the
//! scenes they always were (a golden file written from the code before held-out layouts existed).
//!
//! `BRIDGEVLA_BLESS=1 cargo test -p bridgevla-sim --test layouts` rewrites the golden file; do that only
//! when the paper scenes are meant to change.

use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};

/// Every number of a setup that a rollout depends on, printed exactly (`{:?}` of an f64 round-trips).
fn fingerprint(s: &Setup) -> String {
    let iso = |p: &nalgebra::Isometry3<f64>| {
        let t = p.translation.vector;
        let q = p.rotation.coords;
        format!("t {:?} {:?} {:?} q {:?} {:?} {:?} {:?}", t.x, t.y, t.z, q.x, q.y, q.z, q.w)
    };
    let mut out = format!(
        "instruction {:?}\nside {} object {} other {} goal {:?} extent {:?}\nhead {}\n",
        s.instruction,
        s.side,
        s.object,
        s.other,
        s.goal,
        s.extent,
        iso(&s.layout.head)
    );
    for r in &s.layout.rest {
        out += &format!("rest {}\n", iso(r));
    }
    for f in &s.layout.fixtures {
        out += &format!("fixture {f:?}\n");
    }
    for o in &s.layout.objects {
        out += &format!(
            "object {:?} {:?} {:?} {:?} {} fixed {}\n",
            o.name,
            o.noun,
            o.shape,
            o.rgba,
            iso(&o.pose),
            o.fixed_until_grasped
        );
    }
    out
}

fn paper_scenes() -> String {
    let mut out = String::new();
    for task in TaskKind::ALL {
        for scene in 0..2u8 {
            let s = Setup::new(task, Embodiment::Robot, LayoutMode::Eval { scene });
            out += &format!("## {} scene {scene}\n{}", task.name(), fingerprint(&s));
        }
    }
    out
}

#[test]
fn the_paper_protocol_scenes_are_unchanged() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/paper_scenes.txt");
    let now = paper_scenes();
    if std::env::var_os("BRIDGEVLA_BLESS").is_some() {
        std::fs::write(&path, &now).unwrap();
    }
    let golden = std::fs::read_to_string(&path).unwrap();
    for (i, (a, b)) in golden.lines().zip(now.lines()).enumerate() {
        assert_eq!(a, b, "paper scene line {} changed", i + 1);
    }
    assert_eq!(golden.lines().count(), now.lines().count());
}
