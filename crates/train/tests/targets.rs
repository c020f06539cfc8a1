//! Binding draws follow their configured probabilities; human data and stages restrict the sets.

use bridgevla_actions::rng::{DrawKey, Stream};
use bridgevla_actions::{Component, ComponentSet, HumanActions, SourceKind};
use bridgevla_train::targets::{Binding, targets};

#[test]
fn binding_draws_follow_their_probabilities() {
    let binding = Binding {
        predict: 0.5,
        include: 0.3,
        substitute: 0.2,
    };
    let sets = Binding::sets();
    let mut counts = [0usize; 3];
    let n = 60_000u64;
    for sample in 0..n {
        let mut rng = DrawKey {
            seed: 11,
            step: 2,
            sample,
            repeat: 0,
        }
        .stream(Stream::Targets);
        let set = binding.draw(SourceKind::Robot, ComponentSet::ALL, ComponentSet::ALL, &mut rng);
        counts[sets
            .iter()
            .position(|s| *s == set)
            .expect("one of the three sets")] += 1;
    }
    for (c, p) in counts.iter().zip([0.5, 0.3, 0.2]) {
        let f = *c as f64 / n as f64;
        assert!(
            (f - p).abs() < 4.0 * (p * (1.0 - p) / n as f64).sqrt(),
            "{f} vs {p}"
        );
    }
}

#[test]
fn human_data_and_stages_restrict_targets() {
    let mut rng = DrawKey {
        seed: 0,
        step: 0,
        sample: 0,
        repeat: 0,
    }
    .stream(Stream::Targets);
    let b = Binding::default();
    let lab = SourceKind::HumanLab
        .supervision(HumanActions::Bridging)
        .components;
    // Binding never touches human samples.
    for _ in 0..100 {
        assert_eq!(
            b.draw(SourceKind::HumanLab, lab, ComponentSet::ALL, &mut rng),
            lab
        );
    }
    // Stage I supervises wrist3d only, whatever the data carries.
    let stage1 = ComponentSet::single(Component::Wrist3d);
    for _ in 0..100 {
        let set = targets(Some(&b), SourceKind::Robot, ComponentSet::ALL, stage1, &mut rng);
        assert!(set.is_empty() || set == stage1, "{set}");
    }
    // Without binding (the upper-bound ablation trains robot demos with the human objective).
    assert_eq!(
        targets(None, SourceKind::Robot, lab, ComponentSet::ALL, &mut rng),
        lab
    );
    // "w/o wrist3d": the inference set only.
    let set =
        Binding::without_wrist3d().draw(SourceKind::Robot, ComponentSet::ALL, ComponentSet::ALL, &mut rng);
    assert_eq!(set.to_string(), "{eef6d, gripper}");
    assert!(
        Binding {
            predict: 0.0,
            include: 0.0,
            substitute: 0.0
        }
        .validate()
        .is_err()
    );
    assert!(
        Binding {
            predict: -1.0,
            ..Binding::default()
        }
        .validate()
        .is_err()
    );
}

#[test]
fn overrides_name_what_failed() {
    use bridgevla_train::overrides::apply_overrides;
    let mut t: toml::Table = toml::from_str("stage = \"II\"\n[optim]\nlr = 1e-3\n").unwrap();
    apply_overrides(
        &mut t,
        &["optim.lr=2e-4".into(), "supervise=[\"wrist3d\"]".into()],
    )
    .unwrap();
    assert_eq!(t["optim"]["lr"].as_float(), Some(2e-4));
    assert_eq!(t["supervise"].as_array().map(Vec::len), Some(1));
    let err = apply_overrides(&mut t, &["stage.x=1".into()]).unwrap_err();
    assert!(err.contains("stage is not a table"), "{err}");
    assert!(
        apply_overrides(&mut t, &["novalue".into()])
            .unwrap_err()
            .contains("key=value")
    );
    assert!(
        apply_overrides(&mut t, &["a..b=1".into()])
            .unwrap_err()
            .contains("empty key")
    );
}
