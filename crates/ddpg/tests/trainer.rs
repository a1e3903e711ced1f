//! Short real runs: learning improves the return, runs are deterministic and resume exactly,
//! `linear` keeps its class-K, and non-finite updates never reach the weights.

use std::path::Path;

use amcbf_ddpg::{Method, RunConfig, Trainer, Transition};
use amcbf_envs::{Kappa, Scenario};

fn tiny(name: &str) -> Scenario {
    let mut s = Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenarios/{name}.toml")),
    )
    .unwrap();
    s.training.hidden = vec![32, 32];
    s.training.batch_size = 32;
    s.training.warmup_steps = 200;
    s.training.update_every = 2;
    s.evaluation.episodes = 5;
    s
}

fn trainer(s: &Scenario, method: Method, seed: u64) -> Trainer {
    Trainer::new(RunConfig {
        scenario: s.clone(),
        method,
        seed,
    })
    .unwrap()
}

#[test]
fn a_short_run_improves_the_evaluation_return() {
    let s = tiny("optimality");
    let mut t = trainer(&s, Method::Amcbf, 1);
    let before = t.evaluate().0.mean_return;
    let out = t.run(Some(12), &mut |_| {});
    let after = out.eval.mean_return;
    eprintln!(
        "untrained return {before:.1}, after 12 episodes {after:.1} ({} updates)",
        out.updates
    );
    assert!(out.updates > 200, "{} updates", out.updates);
    assert!(
        after > before + 0.1 * before.abs(),
        "return {before} -> {after}"
    );
}

#[test]
fn same_seed_gives_identical_results() {
    let s = tiny("feasibility");
    let run = || {
        let mut t = trainer(&s, Method::Amcbf, 3);
        let out = t.run(Some(2), &mut |_| {});
        (
            serde_json::to_string(&t.params_json()).unwrap(),
            serde_json::to_string(&out.eval).unwrap(),
            out.episodes,
        )
    };
    let (a, b) = (run(), run());
    assert_eq!(a.0, b.0, "params differ");
    assert_eq!(a.1, b.1, "metrics differ");
    assert_eq!(a.2, b.2, "training logs differ");
}

#[test]
fn a_resumed_run_ends_identical_to_the_uninterrupted_one() {
    let s = tiny("optimality");
    let mut straight = trainer(&s, Method::Amcbf, 5);
    straight.train(6, &mut |_| {});
    let dir = std::env::temp_dir().join(format!("amcbf-ddpg-resume-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ck = dir.join("run.json");
    let mut first = trainer(&s, Method::Amcbf, 5);
    first.train(3, &mut |_| {});
    first.save_checkpoint(&ck).unwrap();
    drop(first);
    let mut resumed = Trainer::resume(
        RunConfig {
            scenario: s.clone(),
            method: Method::Amcbf,
            seed: 5,
        },
        &ck,
    )
    .unwrap();
    assert_eq!(resumed.episodes_done(), 3);
    resumed.train(3, &mut |_| {});
    assert_eq!(
        serde_json::to_string(&resumed.params_json()).unwrap(),
        serde_json::to_string(&straight.params_json()).unwrap()
    );
    assert_eq!(resumed.output().episodes, straight.output().episodes);
    // A checkpoint of another run is refused.
    let other = Trainer::resume(
        RunConfig {
            scenario: s,
            method: Method::Amcbf,
            seed: 6,
        },
        &ck,
    );
    assert!(other.is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn linear_leaves_the_class_k_unchanged() {
    let s = tiny("optimality");
    let mut t = trainer(&s, Method::Linear, 2);
    let before = t.kappa().clone();
    let out = t.run(Some(4), &mut |_| {});
    assert!(out.updates > 0);
    assert_eq!(t.kappa(), &before);
    assert_eq!(t.kappa(), &Kappa::linear(&s).unwrap());
}

#[test]
fn a_non_finite_update_is_skipped_and_never_reaches_the_weights() {
    let s = tiny("optimality");
    let mut t = trainer(&s, Method::Amcbf, 4);
    t.train(1, &mut |_| {});
    let poisoned = Transition {
        x: vec![0.0; 3],
        goal: vec![2.0, 2.0, 0.7],
        u_rl: vec![0.0; 3],
        u_r: vec![0.0; 3],
        r: f64::NAN,
        x_next: vec![0.0; 3],
        done: false,
    };
    let before = (
        t.actor().params().to_vec(),
        t.critic().params().to_vec(),
        t.kappa().params(),
    );
    let mut poisoned_buffer = amcbf_ddpg::ReplayBuffer::new(10);
    poisoned_buffer.push(poisoned);
    *t.replay_mut() = poisoned_buffer;
    let skipped = t.skipped_updates();
    t.update();
    assert_eq!(t.skipped_updates(), skipped + 1);
    assert_eq!(
        (
            t.actor().params().to_vec(),
            t.critic().params().to_vec(),
            t.kappa().params()
        ),
        before
    );
}
