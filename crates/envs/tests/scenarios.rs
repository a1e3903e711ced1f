//! The real scenarios load; malformed files are refused with their key named; no input panics.

use std::path::{Path, PathBuf};

use amcbf_envs::{Env, Scenario};
use proptest::prelude::*;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn the_three_real_scenarios_are_accepted() {
    for name in ["optimality", "stability", "feasibility"] {
        let s = Scenario::load(&root().join(format!("scenarios/{name}.toml")))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.name, name);
    }
}

#[test]
fn malformed_files_are_refused_naming_their_key() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad");
    let expected = std::fs::read_to_string(dir.join("expected.txt")).unwrap();
    let mut count = 0;
    for line in expected.lines() {
        let (file, key) = line.split_once(' ').unwrap();
        let path = dir.join(file);
        let err = Scenario::load(&path).expect_err(file);
        let first = err.issues[0].to_string();
        assert!(
            !first.contains('\n'),
            "{file}: one line per problem: {first}"
        );
        assert!(
            first.starts_with(&path.display().to_string()),
            "{file}: names the file: {first}"
        );
        assert!(
            err.issues.iter().any(|i| i.to_string().contains(key)),
            "{file}: no issue names `{key}`: {err}"
        );
        count += 1;
    }
    assert!(count >= 20, "only {count} malformed files");
}

#[test]
fn semantic_errors_carry_line_and_column() {
    let text = std::fs::read_to_string(root().join("scenarios/optimality.toml")).unwrap();
    let bad = text.replace("radius = 0.7", "radius = -0.7");
    let err = Scenario::parse(&bad, Path::new("x.toml")).unwrap_err();
    let issue = &err.issues[0];
    assert_eq!(issue.key, "obstacles[0].radius");
    let line = bad
        .lines()
        .position(|l| l.starts_with("radius = -0.7"))
        .unwrap()
        + 1;
    assert_eq!(issue.location.map(|l| l.line), Some(line), "{issue}");
}

proptest! {
    // A fixed seed: the same cases on every run (and in CI), like every other generator here.
    #![proptest_config(ProptestConfig {
        rng_seed: proptest::test_runner::RngSeed::Fixed(2),
        ..ProptestConfig::with_cases(256)
    })]

    #[test]
    fn no_input_panics(text in ".{0,400}") {
        let _ = Scenario::parse(&text, Path::new("fuzz.toml"));
    }

    #[test]
    fn no_mutation_of_a_real_file_panics(cut in 0usize..3000, insert in "[\\[\\]={}\",.0-9a-z\\n -]{0,12}") {
        let text = std::fs::read_to_string(root().join("scenarios/feasibility.toml")).unwrap();
        let mut at = cut.min(text.len());
        while !text.is_char_boundary(at) { at -= 1; }
        let mutated = format!("{}{}{}", &text[..at], insert, &text[at..]);
        let _ = Scenario::parse(&mutated, Path::new("mutated.toml"));
    }
}

#[test]
fn reset_and_step_are_deterministic_under_a_seed() {
    let s = Scenario::load(&root().join("scenarios/feasibility.toml")).unwrap();
    let run = |seed: u64| {
        let mut env = Env::new(&s);
        let mut trace = vec![env.reset(seed)];
        for k in 0..50 {
            let u = [0.3 * (k as f64 * 0.1).sin(), 0.2, -0.1];
            trace.push(env.step(&u).obs);
        }
        trace
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7)[0], run(8)[0]);
}

#[test]
fn overrides_apply_and_are_validated_like_the_file() {
    let path = root().join("scenarios/optimality.toml");
    let set = |o: &[&str]| {
        Scenario::load_with_overrides(&path, &o.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    };
    let s = set(&[
        "training.critic=single",
        "training.critic_lr=0.01",
        "class_k.max_slope=none",
        "training.noise={kind=\"ou\",sigma=0.3,theta=0.15}",
        "class_k.linear_gains=[3.0]",
        "class_k.tuned_gains=[2.5]",
    ])
    .unwrap();
    assert_eq!(s.class_k.tuned_gains, Some(vec![2.5]));
    assert_eq!(s.training.critic, amcbf_envs::CriticKind::Single);
    assert_eq!(s.training.critic_lr, 0.01);
    assert_eq!(s.class_k.max_slope, None);
    assert_eq!(s.class_k.linear_gains, vec![3.0]);
    assert!(matches!(s.training.noise, amcbf_envs::Noise::Ou { .. }));
    // No override: the file itself.
    assert_eq!(set(&[]).unwrap(), Scenario::load(&path).unwrap());
    // The study's seed count survives other overrides, can be replaced or unset, and is not
    // part of a run's serialized settings.
    let seeds = set(&["evaluation.seeds=12"]).unwrap();
    assert_eq!(seeds.evaluation.seeds, Some(12));
    let file = Scenario::load(&path).unwrap().evaluation.seeds;
    assert_eq!(set(&["training.tau=0.01"]).unwrap().evaluation.seeds, file);
    assert_eq!(
        set(&["evaluation.seeds=none"]).unwrap().evaluation.seeds,
        None
    );
    assert!(!toml::to_string(&seeds).unwrap().contains("\nseeds ="));
    for (bad, names) in [
        ("training.reward_scale=nan", "training.reward_scale"),
        ("training.reward_scale=inf", "training.reward_scale"),
        ("training.critic=triple", "--set"),
        ("training.no_such_key=1", "no_such_key"),
        ("training", "key=value"),
        ("training..tau=0.1", "dotted"),
        ("class_k.linear_gains=[1.0, 2.0]", "class_k.linear_gains"),
        ("class_k.tuned_gains=[1.0, 2.0]", "class_k.tuned_gains"),
        ("class_k.tuned_gains=[0.0]", "class_k.tuned_gains"),
        ("filter.margin=-1.0", "filter.margin"),
        ("evaluation.seeds=0", "evaluation.seeds"),
        ("training.buffer_capacity=1000000000000", "at most 10000000"),
        ("training.episodes=100000000000", "at most 10000000"),
        ("training.hidden=[4096, 4096, 4096]", "33554432 weights"),
        (
            "training.hidden=[8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8]",
            "at most 16 layers",
        ),
        ("evaluation.seeds=100000", "evaluation.seeds"),
    ] {
        let err = set(&[bad]).expect_err(bad).to_string();
        assert!(err.contains(names), "{bad}: {err}");
        assert!(err.contains("optimality.toml"), "{bad}: {err}");
    }
    // A batch, network and horizon each allowed, but together more memory than an update may
    // take: refused with the number and the limit.
    let big = [
        "training.batch_size=4096",
        "training.horizon=50",
        "training.hidden=[1024, 1024]",
    ];
    let err = set(&big).expect_err("too many activations").to_string();
    assert!(
        err.contains("427819008 activations per update, at most 268435456"),
        "{err}"
    );
}

/// Every float leaf of a TOML document, as key paths (`obstacles[0].center[1]`).
fn float_keys(v: &toml::Value, path: &str, out: &mut Vec<String>) {
    match v {
        toml::Value::Float(_) => out.push(path.to_string()),
        toml::Value::Table(t) => {
            for (k, v) in t {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                float_keys(v, &p, out);
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                float_keys(v, &format!("{path}[{i}]"), out);
            }
        }
        _ => {}
    }
}

/// The value at `path` in `v`.
fn at<'a>(v: &'a mut toml::Value, path: &str) -> &'a mut toml::Value {
    let mut here = v;
    for part in path.split('.') {
        let (name, indices) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        here = here.get_mut(name).expect("a key of the document");
        for ix in indices.split(']').filter(|s| !s.is_empty()) {
            let i: usize = ix.trim_start_matches('[').parse().unwrap();
            here = here.get_mut(i).expect("an element of the array");
        }
    }
    here
}

#[test]
fn every_float_key_of_every_scenario_file_refuses_non_finite_values_with_a_location() {
    let mut files: Vec<PathBuf> = ["optimality", "stability", "feasibility"]
        .iter()
        .map(|e| root().join(format!("scenarios/{e}.toml")))
        .collect();
    for entry in std::fs::read_dir(root().join("scenarios/variants")).unwrap() {
        files.push(entry.unwrap().path());
    }
    let mut checked = 0;
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let doc: toml::Value = toml::from_str(&text).unwrap();
        let mut keys = Vec::new();
        float_keys(&doc, "", &mut keys);
        // A variant sets only what differs from its base (`extends`).
        let variant = text.contains("extends = ");
        assert!(
            keys.len() >= if variant { 3 } else { 20 },
            "{}: {} float keys",
            file.display(),
            keys.len()
        );
        for key in &keys {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut d = doc.clone();
                *at(&mut d, key) = toml::Value::Float(bad);
                let mutated = toml::to_string(&d).unwrap();
                let err = Scenario::parse(&mutated, file)
                    .expect_err(&format!("{}: {key} = {bad} was accepted", file.display()));
                let issue = err
                    .issues
                    .iter()
                    .find(|i| i.key == *key)
                    .unwrap_or_else(|| {
                        panic!(
                            "{}: {key} = {bad}: no issue names it: {err}",
                            file.display()
                        )
                    });
                assert!(issue.message.contains("finite"), "{issue}");
                let loc = issue.location.expect("located");
                let line = mutated.lines().nth(loc.line - 1).unwrap();
                let leaf = key.rsplit('.').next().unwrap();
                let leaf = leaf.split('[').next().unwrap();
                assert!(
                    line.contains(leaf),
                    "{key} located at line {} which reads {line:?}",
                    loc.line
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 500, "{checked} mutations");
}

/// Every scenario file, the three experiments and their variants.
fn every_scenario_file() -> Vec<PathBuf> {
    let mut files = Vec::new();
    for dir in ["scenarios", "scenarios/variants"] {
        for entry in std::fs::read_dir(root().join(dir)).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "toml") {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

/// Tuning runs (`evaluation.split = "tuning"`, what `reproduce --tuning` sets) and reported runs
/// share no evaluation episode: across every experiment and variant, the reset seeds of the
/// (file, split) pairs are disjoint, and so are their start/goal pairs. Each variant has held-out
/// episodes of its own, not its training scenario's.
#[test]
fn tuning_and_reported_runs_share_no_evaluation_episode() {
    let files = every_scenario_file();
    assert!(files.len() >= 9, "{files:?}");
    let mut seen: std::collections::HashMap<Vec<u64>, String> = Default::default();
    let mut ranges: Vec<(u64, u64, String)> = Vec::new();
    for f in &files {
        for split in ["report", "tuning"] {
            let s = Scenario::load_with_overrides(f, &[format!("evaluation.split={split}")])
                .unwrap_or_else(|e| panic!("{e}"));
            let e = &s.evaluation;
            let label = format!("{} ({split})", f.display());
            let first = e.episode_seed(0);
            ranges.push((first, first + e.episodes as u64, label.clone()));
            let mut env = Env::new(&s);
            for k in 0..e.episodes as u64 {
                env.reset(e.episode_seed(k));
                let st = env.state();
                let key: Vec<u64> = st.x[..3]
                    .iter()
                    .chain(&st.goal)
                    .map(|v| v.to_bits())
                    .collect();
                if let Some(other) = seen.insert(key, label.clone()) {
                    panic!("{label}: episode {k} has the start and goal of an episode of {other}");
                }
            }
        }
    }
    ranges.sort();
    for w in ranges.windows(2) {
        assert!(
            w[0].1 <= w[1].0,
            "{} and {} share reset seeds",
            w[0].2,
            w[1].2
        );
    }
    // The tuning split needs a tuning seed, and one whose episodes meet the reported ones is
    // refused, naming the key.
    let path = root().join("scenarios/optimality.toml");
    let err = Scenario::load_with_overrides(&path, &["evaluation.tuning_seed=1010".to_string()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("evaluation.tuning_seed"), "{err}");
}

/// `evaluation.curve_episodes` comes with `evaluation.curve_full` and both are at least 1; the
/// error names the key. The checkpoints' episode counts follow the rule.
#[test]
fn a_curve_of_few_episodes_needs_its_full_last_checkpoints() {
    let path = root().join("scenarios/stability.toml");
    let load = |o: &[&str]| {
        Scenario::load_with_overrides(&path, &o.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    };
    for (o, key) in [
        (
            &["evaluation.curve_episodes=0"][..],
            "evaluation.curve_episodes",
        ),
        (&["evaluation.curve_full=0"][..], "evaluation.curve_full"),
    ] {
        let err = load(o).unwrap_err().to_string();
        assert!(err.contains(key), "{o:?}: {err}");
    }
    let s = load(&[
        "evaluation.curve_episodes=20",
        "evaluation.curve_full=10",
        "evaluation.episodes=100",
    ])
    .unwrap();
    let e = &s.evaluation;
    // A run of 600 episodes with a checkpoint every 20: the last 10 are 420..=600.
    assert_eq!(e.curve_episodes_at(400, 600, 20), 20);
    assert_eq!(e.curve_episodes_at(420, 600, 20), 100);
    assert_eq!(e.curve_episodes_at(600, 600, 20), 100);
    // More than the evaluation's episodes means all of them.
    let s = load(&["evaluation.curve_episodes=500", "evaluation.curve_full=10"]).unwrap();
    assert_eq!(
        s.evaluation.curve_episodes_at(20, 600, 20),
        s.evaluation.episodes
    );
}

/// With `episode.goal_speed`, the second-order car reaches the goal only at rest: the same
/// position is the goal at rest and not at speed; without the setting, at any speed. The
/// first-order car, which has no speed state, refuses the setting.
#[test]
fn the_goal_at_rest_needs_a_low_speed() {
    let path = root().join("scenarios/feasibility.toml");
    let load = |o: &[&str]| {
        Scenario::load_with_overrides(&path, &o.iter().map(|s| s.to_string()).collect::<Vec<_>>())
            .unwrap_or_else(|e| panic!("{e}"))
    };
    let goal = [2.0, 2.0, 0.0];
    let at = |v: f64| [2.05, 2.0, 0.0, v, 0.0, 0.0];
    let env = Env::new(&load(&["episode.goal_speed=0.1"]));
    assert_eq!(
        env.terminal_end(&at(0.05), &goal),
        Some(amcbf_envs::EpisodeEnd::Goal)
    );
    assert_eq!(env.terminal_end(&at(0.5), &goal), None);
    // The committed file sets the goal at rest (0.2); without the setting, any speed arrives.
    assert_eq!(load(&[]).episode.goal_speed, Some(0.2));
    let mut without = load(&[]);
    without.episode.goal_speed = None;
    let any_speed = Env::new(&without);
    assert_eq!(
        any_speed.terminal_end(&at(0.5), &goal),
        Some(amcbf_envs::EpisodeEnd::Goal)
    );
    let first = root().join("scenarios/optimality.toml");
    let err = Scenario::load_with_overrides(&first, &["episode.goal_speed=0.1".to_string()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("episode.goal_speed") && err.contains("second-order"),
        "{err}"
    );
    let err = Scenario::load_with_overrides(&path, &["episode.goal_speed=-1.0".to_string()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("episode.goal_speed"), "{err}");
}

/// `class_k.form = "discrete"` builds the discrete-time functions, started at the linear gain;
/// it is refused for the second-order car and for a gain at or beyond `1 / dt`, by key.
#[test]
fn the_discrete_form_is_built_for_the_first_order_car_only() {
    let opt = root().join("scenarios/optimality.toml");
    let s = Scenario::load_with_overrides(&opt, &["class_k.form=\"discrete\"".to_string()])
        .unwrap_or_else(|e| panic!("{e}"));
    let kappa = s
        .class_k_networks(&mut <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(0))
        .unwrap();
    assert!(matches!(kappa, amcbf_nets::Kappa::Discrete(_)));
    let gain = s.class_k.linear_gains[0];
    let (v, _) = kappa.eval(0, &[-0.5, 0.0, 0.25]);
    for (z, v) in [-0.5, 0.0, 0.25].iter().zip(v) {
        assert!((v - gain * z).abs() < 1e-12, "kappa({z}) = {v}");
    }
    // The default form is left out of the serialised scenario (fingerprints stay as they were).
    let plain = Scenario::load(&opt).unwrap();
    assert!(!toml::to_string(&plain).unwrap().contains("form"));
    let feas = root().join("scenarios/feasibility.toml");
    let err = Scenario::load_with_overrides(&feas, &["class_k.form=\"discrete\"".to_string()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("class_k.form") && err.contains("first-order"),
        "{err}"
    );
    let err = Scenario::load_with_overrides(
        &opt,
        &[
            "class_k.form=\"discrete\"".to_string(),
            "class_k.linear_gains=[10.0]".to_string(),
        ],
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("class_k.linear_gains") && err.contains("1/dt"),
        "{err}"
    );
}

#[test]
fn a_variant_is_its_base_with_only_the_world_and_the_evaluation_episodes_changed() {
    for e in ["optimality", "stability", "feasibility"] {
        let base = Scenario::load(&root().join(format!("scenarios/{e}.toml"))).unwrap();
        for v in ["moved", "rotated"] {
            let path = root().join(format!("scenarios/variants/{e}-{v}.toml"));
            let text = std::fs::read_to_string(&path).unwrap();
            assert!(text.contains(&format!("extends = \"../{e}.toml\"")), "{v}");
            let mut var = Scenario::load(&path).unwrap();
            assert_eq!(var.name, format!("{e}-{v}"));
            assert_ne!(
                var.evaluation.seed, base.evaluation.seed,
                "held-out episodes"
            );
            // Put back what a variant may change: the rest is the base's.
            var.name = base.name.clone();
            var.obstacles = base.obstacles.clone();
            var.start = base.start.clone();
            var.goal = base.goal.clone();
            var.evaluation.seed = base.evaluation.seed;
            var.evaluation.tuning_seed = base.evaluation.tuning_seed;
            assert_eq!(var, base, "{e}-{v}");
        }
    }
}

#[test]
fn extends_refuses_a_missing_base_a_cycle_and_a_bad_key_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("amcbf-extends-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let base = root().join("scenarios/optimality.toml");
    let missing = write(
        "missing.toml",
        "extends = \"no-such-base.toml\"\nname = \"m\"\n",
    );
    let err = Scenario::load(&missing).unwrap_err().to_string();
    assert!(
        err.contains("missing.toml:1:") && err.contains("no-such-base.toml"),
        "{err}"
    );
    write("a.toml", "extends = \"b.toml\"\nname = \"a\"\n");
    let b = write("b.toml", "extends = \"a.toml\"\nname = \"b\"\n");
    let err = Scenario::load(&b).unwrap_err().to_string();
    assert!(err.contains("cycle") && err.contains("a.toml"), "{err}");
    let own = write("own.toml", "extends = \"own.toml\"\n");
    assert!(Scenario::load(&own)
        .unwrap_err()
        .to_string()
        .contains("cycle"));
    let not_a_path = write("n.toml", "extends = 3\n");
    assert!(Scenario::load(&not_a_path)
        .unwrap_err()
        .to_string()
        .contains("extends: must be the path"));
    // A bad value set by the child is its file's, located on its line; an unknown key too.
    let rel = base.display().to_string();
    let bad = write(
        "bad.toml",
        &format!("extends = {rel:?}\nname = \"bad\"\n\n[training]\ntau = -1.0\n"),
    );
    let err = Scenario::load(&bad).unwrap_err();
    let issue = &err.issues[0];
    assert!(
        issue.file.ends_with("bad.toml") && issue.key == "training.tau",
        "{err}"
    );
    assert_eq!(issue.location.map(|l| l.line), Some(5), "{err}");
    let unknown = write(
        "unknown.toml",
        &format!("extends = {rel:?}\n\n[training]\nno_such_key = 1\n"),
    );
    let err = Scenario::load(&unknown).unwrap_err().to_string();
    assert!(
        err.contains("unknown.toml") && err.contains("no_such_key"),
        "{err}"
    );
    // A child that changes one number gets exactly that.
    let ok = write(
        "ok.toml",
        &format!("extends = {rel:?}\nname = \"ok\"\n\n[training]\ntau = 0.01\n"),
    );
    let s = Scenario::load(&ok).unwrap();
    let mut want = Scenario::load(&base).unwrap();
    want.name = "ok".to_string();
    want.training.tau = 0.01;
    assert_eq!(s, want);
    std::fs::remove_dir_all(dir).unwrap();
}
