//! Short real runs: learning improves the return, runs are deterministic and resume exactly,
//! `linear` keeps its class-K, and non-finite updates never reach the weights.

use std::path::Path;

use amcbf_ddpg::{Method, RunConfig, Trainer, Transition};
use amcbf_envs::Scenario;
use amcbf_nets::Params;
use rand::{Rng, SeedableRng};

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
    let out = t.run(Some(12), &mut |_| {}).unwrap();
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

/// Two runs of one seed give the same parameters, metrics and logs, bit for bit, after real
/// updates (counted, and the parameters moved from their initial values).
#[test]
fn same_seed_gives_identical_results() {
    let mut s = tiny("feasibility");
    s.training.warmup_steps = 50;
    let initial = serde_json::to_string(&trainer(&s, Method::Amcbf, 3).params_json()).unwrap();
    let run = || {
        let mut t = trainer(&s, Method::Amcbf, 3);
        let out = t.run(Some(2), &mut |_| {}).unwrap();
        assert!(out.updates >= 20, "{} updates", out.updates);
        (
            serde_json::to_string(&t.params_json()).unwrap(),
            serde_json::to_string(&out.eval).unwrap(),
            out.episodes,
        )
    };
    let (a, b) = (run(), run());
    assert_ne!(a.0, initial, "no update changed the parameters");
    assert_eq!(a.0, b.0, "params differ");
    assert_eq!(a.1, b.1, "metrics differ");
    assert_eq!(a.2, b.2, "training logs differ");
}

#[test]
fn a_resumed_run_ends_identical_to_the_uninterrupted_one() {
    let s = tiny("optimality");
    let mut straight = trainer(&s, Method::Amcbf, 5);
    straight.train(6, &mut |_| {}).unwrap();
    let dir = std::env::temp_dir().join(format!("amcbf-ddpg-resume-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ck = dir.join("run.json");
    let mut first = trainer(&s, Method::Amcbf, 5);
    first.train(3, &mut |_| {}).unwrap();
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
    resumed.train(3, &mut |_| {}).unwrap();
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

/// `with_checkpoints` writes a checkpoint every `checkpoint_every` episodes while training
/// (not only at the end of `run`): after 5 episodes with a checkpoint every 2, the file holds
/// episode 4, and the run resumed from it ends identical to the uninterrupted one.
#[test]
fn checkpoints_are_written_during_training_and_resume_exactly() {
    let mut s = tiny("optimality");
    s.training.checkpoint_every = 2;
    let dir = std::env::temp_dir().join(format!("amcbf-ddpg-every-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ck = dir.join("checkpoint.safetensors");
    let mut written = Vec::new();
    let mut killed = trainer(&s, Method::Amcbf, 8).with_checkpoints(ck.clone());
    killed
        .train(5, &mut |p| {
            if ck.is_file() {
                written.push(p.done);
            }
            let _ = std::fs::remove_file(&ck);
        })
        .unwrap();
    assert_eq!(written, [2, 4], "checkpoints seen after these episodes");
    let mut killed = trainer(&s, Method::Amcbf, 8).with_checkpoints(ck.clone());
    killed.train(5, &mut |_| {}).unwrap();
    drop(killed);
    let cfg = RunConfig {
        scenario: s.clone(),
        method: Method::Amcbf,
        seed: 8,
    };
    let mut resumed = Trainer::resume(cfg, &ck).unwrap();
    assert_eq!(resumed.episodes_done(), 4);
    resumed.train(2, &mut |_| {}).unwrap();
    let mut straight = trainer(&s, Method::Amcbf, 8);
    straight.train(6, &mut |_| {}).unwrap();
    assert!(straight.output().updates > 100);
    assert_eq!(
        serde_json::to_string(&resumed.params_json()).unwrap(),
        serde_json::to_string(&straight.params_json()).unwrap()
    );
    assert_eq!(resumed.output().episodes, straight.output().episodes);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn linear_leaves_the_class_k_unchanged() {
    let s = tiny("optimality");
    let mut t = trainer(&s, Method::Linear, 2);
    let before = t.kappa().clone();
    let out = t.run(Some(4), &mut |_| {}).unwrap();
    assert!(out.updates > 0);
    assert_eq!(t.kappa(), &before);
    assert_eq!(t.kappa(), &s.linear_class_k().unwrap());
}

#[test]
fn a_non_finite_update_is_skipped_and_never_reaches_the_weights() {
    let s = tiny("optimality");
    let mut t = trainer(&s, Method::Amcbf, 4);
    t.train(1, &mut |_| {}).unwrap();
    let poisoned = Transition {
        x: vec![0.0; 3],
        goal: vec![2.0, 2.0, 0.7],
        obstacles: vec![0.5, 0.5, 0.7],
        u_rl: vec![0.0; 3],
        u_r: vec![0.0; 3],
        r: f64::NAN,
        x_next: vec![0.0; 3],
        done: false,
    };
    let before = (
        t.actor().params().to_vec(),
        t.critics()
            .iter()
            .map(|c| c.params().to_vec())
            .collect::<Vec<_>>(),
        t.kappa().tensors().into_iter().cloned().collect::<Vec<_>>(),
    );
    let good = t.replay_mut().clone();
    let mut poisoned_buffer = amcbf_ddpg::ReplayBuffer::new(10);
    poisoned_buffer.push(poisoned);
    *t.replay_mut() = poisoned_buffer;
    let skipped = t.skipped_updates();
    t.update();
    assert_eq!(t.skipped_updates(), skipped + 1);
    assert_eq!(
        (
            t.actor().params().to_vec(),
            t.critics()
                .iter()
                .map(|c| c.params().to_vec())
                .collect::<Vec<_>>(),
            t.kappa().tensors().into_iter().cloned().collect::<Vec<_>>()
        ),
        before
    );
    // The next update on good data is a normal one.
    *t.replay_mut() = good;
    t.update();
    assert_eq!(t.skipped_updates(), skipped + 1);
    for (c, (k, b)) in t.critics().iter().zip(before.1.iter().enumerate()) {
        assert_ne!(c.params(), &b[..], "critic {k} not updated");
    }
}

/// A short `linear` run learns the task on a small scenario: one obstacle off the straight path,
/// start and goal 1.5 apart, 60-step episodes. After 60 episodes the deterministic policy
/// reaches the goal in most evaluation episodes: a mean of at least 0.6 over the first four
/// seeds (0.0 before training). Single seeds of so short a run vary from 0.0 to 1.0, so the test
/// takes the first four rather than ones that happen to pass.
#[test]
fn a_short_linear_run_reaches_the_goal_on_a_small_scenario() {
    let mut s = tiny("optimality");
    s.obstacles[0].center = [0.0, 1.6];
    s.obstacles[0].radius = 0.4;
    s.start.x = [-0.2, 0.2];
    s.start.y = [-0.2, 0.2];
    s.goal.x = [1.3, 1.5];
    s.goal.y = [-0.1, 0.1];
    s.episode.max_steps = 60;
    s.episode.stuck_window = 20;
    s.training.warmup_steps = 300;
    s.training.batch_size = 64;
    s.training.hidden = vec![64, 64];
    s.training.update_every = 1;
    s.evaluation.episodes = 10;
    let mut rates = Vec::new();
    for seed in 0..4 {
        let mut t = trainer(&s, Method::Linear, seed);
        let before = t.evaluate().0;
        let out = t.run(Some(60), &mut |_| {}).unwrap();
        eprintln!(
            "seed {seed}: success {:.2} -> {:.2}, final distance {:.2} -> {:.2} ({} updates)",
            before.success_rate,
            out.eval.success_rate,
            before.final_distance,
            out.eval.final_distance,
            out.updates
        );
        assert_eq!(out.eval.collision_rate, 0.0);
        assert_eq!(out.eval.out_of_arena_rate, 0.0);
        rates.push(out.eval.success_rate);
    }
    let mean = rates.iter().sum::<f64>() / rates.len() as f64;
    assert!(mean >= 0.6, "success rates {rates:?}");
}

/// The learned class-K functions of a trained `amcbf` run keep the sampled system safe: one
/// filtered RK4 step from safe states near the obstacle, with random `u_RL`, keeps `h >= -1e-9`.
#[test]
fn a_trained_class_k_keeps_one_filtered_step_safe() {
    use amcbf_envs::{Env, EnvState, SafetyFilter};
    use rand::{Rng, SeedableRng};
    let s = tiny("optimality");
    let mut t = trainer(&s, Method::Amcbf, 8);
    let initial = t.kappa().clone();
    t.run(Some(8), &mut |_| {}).unwrap();
    let kappa = t.kappa().clone();
    assert_ne!(kappa, initial, "training should move the class-K functions");
    let mut env = Env::new(&s);
    let mut filter = SafetyFilter::new(&s);
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let o = &s.obstacles[0];
    let mut worst = f64::INFINITY;
    for _ in 0..2000 {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let r = o.radius + rng.random_range(0.0..0.5);
        let x = vec![
            o.center[0] + r * a.cos(),
            o.center[1] + r * a.sin(),
            rng.random_range(-3.0..3.0),
        ];
        let u: Vec<f64> = (0..3).map(|_| rng.random_range(-1.2..1.2)).collect();
        env.set_state(EnvState {
            x: x.clone(),
            goal: vec![10.0, 10.0, 0.0],
            t: 0,
        });
        let f = filter.filter(&x, &u, &kappa);
        assert!(!f.infeasible);
        env.step(&f.u);
        worst = worst.min(env.min_barrier());
    }
    assert!(worst >= -1e-9, "a filtered step reached h = {worst:e}");
}

#[test]
fn more_obstacles_than_the_fast_path_takes_train_through_the_clarabel_fallback() {
    let mut s = tiny("optimality");
    let centres = [
        [-2.5, 0.0],
        [-2.5, 2.0],
        [0.0, -2.5],
        [2.0, -2.5],
        [3.5, 0.0],
        [0.0, 3.5],
        [-1.0, 1.5],
        [1.5, -1.0],
        [3.5, 3.5],
        [-2.5, 3.5],
        [3.5, -2.5],
        [-2.5, -2.0],
        [0.5, 0.5],
    ];
    s.obstacles = centres
        .iter()
        .map(|&center| amcbf_envs::Obstacle {
            center,
            radius: if center == [0.5, 0.5] { 0.5 } else { 0.2 },
        })
        .collect();
    // 13 obstacle rows and 4 wall rows: beyond the exact fast path, so every filter QP (acting,
    // TD targets, the J_H rollout) is solved by Clarabel.
    assert!(s.obstacles.len() + 4 > amcbf_qp::FAST_MAX_ROWS);
    let text = toml::to_string(&s).unwrap();
    let s = Scenario::parse(&text, Path::new("nine-obstacles.toml")).expect("no obstacle cap");
    let mut t = trainer(&s, Method::Amcbf, 5);
    let out = t.run(Some(2), &mut |_| {}).unwrap();
    assert!(out.updates > 0, "{} updates", out.updates);
    assert_eq!(out.skipped_updates, 0);
    assert_eq!(out.eval.collision_rate, 0.0);
    assert!(out.eval.mean_return.is_finite());
}

/// A tuning run (`evaluation.split = "tuning"`) draws from random streams of its own: the
/// run seed plus `TUNING_STREAM`, never a reported run's.
#[test]
fn a_tuning_run_has_random_streams_of_its_own() {
    let report = tiny("optimality");
    let mut tuning = report.clone();
    tuning.evaluation.split = amcbf_envs::EvalSplit::Tuning;
    let cfg = |scenario: &Scenario, seed| RunConfig {
        scenario: scenario.clone(),
        method: Method::Linear,
        seed,
    };
    assert_eq!(cfg(&report, 3).stream_seed(), 3);
    assert_eq!(cfg(&tuning, 3).stream_seed(), amcbf_ddpg::TUNING_STREAM + 3);
    let params = |c: RunConfig| Trainer::new(c).unwrap().actor().params().to_vec();
    assert_ne!(params(cfg(&tuning, 0)), params(cfg(&report, 0)));
    let mut shifted = report.clone();
    shifted.evaluation.split = amcbf_envs::EvalSplit::Report;
    assert_eq!(
        params(cfg(&tuning, 0)),
        params(cfg(&shifted, amcbf_ddpg::TUNING_STREAM))
    );
}

/// `linear-max` filters with the linear class-K at the slope bound, for every function.
#[test]
fn linear_max_filters_at_the_slope_bound() {
    for name in ["optimality", "feasibility"] {
        let s = tiny(name);
        let bound = s.class_k.max_slope.unwrap();
        let t = trainer(&s, Method::LinearMax, 0);
        let gains = vec![bound; s.class_k.linear_gains.len()];
        assert_eq!(
            t.kappa(),
            &amcbf_envs::Kappa::linear(&gains).unwrap(),
            "{name}"
        );
        let mut none = s.clone();
        none.class_k.max_slope = None;
        let err = Trainer::new(RunConfig {
            scenario: none,
            method: Method::LinearMax,
            seed: 0,
        })
        .err()
        .unwrap()
        .to_string();
        assert!(err.contains("class_k.max_slope"), "{err}");
    }
}

/// `linear-tuned` filters with the linear class-K at `class_k.tuned_gains` (the walls keep the
/// scenario's linear gains), and refuses to start without them, naming the key.
#[test]
fn linear_tuned_filters_at_the_tuned_gains() {
    for (name, gains) in [("optimality", vec![2.5]), ("feasibility", vec![3.0, 0.7])] {
        let mut s = tiny(name);
        s.class_k.tuned_gains = Some(gains.clone());
        let t = trainer(&s, Method::LinearTuned, 0);
        assert_eq!(
            t.kappa(),
            &amcbf_envs::Kappa::linear(&gains).unwrap(),
            "{name}"
        );
        s.class_k.tuned_gains = None;
        let err = Trainer::new(RunConfig {
            scenario: s,
            method: Method::LinearTuned,
            seed: 0,
        })
        .err()
        .unwrap()
        .to_string();
        assert!(err.contains("class_k.tuned_gains"), "{err}");
    }
}

/// A `shielded` run trains (counted updates), is deterministic, keeps the linear class-K, and
/// learns something else than `linear` from the same seed: its critic scores `u_RL`.
#[test]
fn a_shielded_run_trains_with_the_filter_in_the_environment() {
    let s = tiny("optimality");
    let run = |method| {
        let mut t = trainer(&s, method, 4);
        let out = t.run(Some(3), &mut |_| {}).unwrap();
        assert!(out.updates > 100, "{method:?}: {} updates", out.updates);
        (t.actor().params().to_vec(), t.kappa().clone())
    };
    let (a, b) = (run(Method::Shielded), run(Method::Shielded));
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, s.linear_class_k().unwrap());
    let linear = run(Method::Linear);
    assert_ne!(a.0, linear.0);
}

/// `training.products = "f32"` reaches the learner: with layers wide enough for the `f32`
/// products ([`amcbf_tape::perf::F32_MIN_MACS`]) the parameters after real updates differ from the
/// `f64` run's, stay within `f32` rounding's reach of them, and two `f32` runs agree bit for bit.
#[test]
fn f32_products_change_the_learner_deterministically() {
    let mut s = tiny("optimality");
    s.training.hidden = vec![128, 64];
    s.training.batch_size = 64;
    s.training.warmup_steps = 64;
    s.training.update_every = 1;
    let params = |products| {
        let mut s = s.clone();
        s.training.products = products;
        let mut t = trainer(&s, Method::Linear, 2);
        // A few updates: enough to move the weights, few enough that the rounding has not yet
        // sent the two runs apart.
        t.train(1, &mut |_| {}).unwrap();
        for _ in 0..5 {
            t.update();
        }
        serde_json::to_value(t.params_json()).unwrap()
    };
    let exact = params(amcbf_envs::Products::F64);
    let (a, b) = (
        params(amcbf_envs::Products::F32),
        params(amcbf_envs::Products::F32),
    );
    assert_eq!(a, b, "two f32 runs differ");
    assert_ne!(a, exact, "f32 products changed nothing");
    let flat = |v: &serde_json::Value| -> Vec<f64> {
        let mut out = Vec::new();
        let mut stack = vec![v.clone()];
        while let Some(v) = stack.pop() {
            match v {
                serde_json::Value::Number(n) => out.push(n.as_f64().unwrap()),
                serde_json::Value::Array(a) => stack.extend(a),
                serde_json::Value::Object(o) => stack.extend(o.into_iter().map(|(_, v)| v)),
                _ => {}
            }
        }
        out
    };
    let (fa, fe) = (flat(&a), flat(&exact));
    assert_eq!(fa.len(), fe.len());
    let gap = fa
        .iter()
        .zip(&fe)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(gap < 1e-3, "f32 run {gap} away from the f64 run");
}

/// `amcbf-ctx` on both cars: its gate is trained (its weights move from the constant start, so
/// the context reaches the gradient through the filter and `J_H`), the run is the same bit for
/// bit twice, and a run resumed from a checkpoint ends identical to the uninterrupted one.
#[test]
fn the_contextual_gate_learns_deterministically_and_resumes_exactly() {
    let dir = std::env::temp_dir().join(format!("amcbf-ddpg-ctx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for name in ["optimality", "feasibility"] {
        let mut s = tiny(name);
        s.training.warmup_steps = 100;
        let start = trainer(&s, Method::AmcbfCtx, 7);
        let gate = |t: &Trainer| t.kappa().gate().expect("a gate").params().to_vec();
        let gate0 = gate(&start);
        let mut straight = trainer(&s, Method::AmcbfCtx, 7);
        straight.train(4, &mut |_| {}).unwrap();
        assert!(
            straight.output().updates > 50,
            "{name}: {}",
            straight.output().updates
        );
        assert_ne!(gate(&straight), gate0, "{name}: the gate did not move");
        let ck = dir.join(format!("{name}.json"));
        let mut first = trainer(&s, Method::AmcbfCtx, 7);
        first.train(2, &mut |_| {}).unwrap();
        first.save_checkpoint(&ck).unwrap();
        drop(first);
        let cfg = RunConfig {
            scenario: s.clone(),
            method: Method::AmcbfCtx,
            seed: 7,
        };
        let mut resumed = Trainer::resume(cfg, &ck).unwrap();
        resumed.train(2, &mut |_| {}).unwrap();
        assert_eq!(
            serde_json::to_string(&resumed.params_json()).unwrap(),
            serde_json::to_string(&straight.params_json()).unwrap(),
            "{name}"
        );
        assert_eq!(
            resumed.output().episodes,
            straight.output().episodes,
            "{name}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// With `evaluation.curve_episodes`, the learning curve's earlier checkpoints evaluate the first
/// few evaluation episodes and its last `curve_full` all of them: those last points, the final
/// evaluation and the training itself are the same, bit for bit, as with every checkpoint
/// evaluated in full, and an earlier point is the metrics of the first episodes alone.
#[test]
fn the_curve_evaluates_few_episodes_early_and_all_in_its_last_checkpoints() {
    let mut s = tiny("optimality");
    s.training.eval_every = 1;
    s.evaluation.episodes = 4;
    let mut few = s.clone();
    few.evaluation.curve_episodes = Some(2);
    few.evaluation.curve_full = Some(3);
    let (mut a, mut b) = (
        trainer(&s, Method::Linear, 5),
        trainer(&few, Method::Linear, 5),
    );
    let (full, short) = (
        a.run(Some(6), &mut |_| {}).unwrap(),
        b.run(Some(6), &mut |_| {}).unwrap(),
    );
    assert!(short.updates > 100, "{} updates", short.updates);
    let counts: Vec<usize> = short.curve.iter().map(|p| p.episodes).collect();
    assert_eq!(counts, [2, 2, 2, 4, 4, 4]);
    assert!(full.curve.iter().all(|p| p.episodes == 4));
    for k in 3..6 {
        assert_eq!(full.curve[k].eval, short.curve[k].eval, "checkpoint {k}");
    }
    assert_eq!(full.eval, short.eval);
    assert_eq!(full.episodes, short.episodes);
    assert_eq!(
        serde_json::to_string(&a.params_json()).unwrap(),
        serde_json::to_string(&b.params_json()).unwrap()
    );
    // The last early point is the first two episodes of the policy after episode 3.
    let mut c = trainer(&s, Method::Linear, 5);
    c.train(3, &mut |_| {}).unwrap();
    assert_eq!(c.evaluate_first(2).0, short.curve[2].eval);
}

/// The final evaluation of a run whose last learning-curve checkpoint evaluated every episode
/// is that checkpoint's (not run again): the same metrics and episode records as evaluating the
/// trained policy afresh, and loading other parameters evaluates again.
#[test]
fn the_final_evaluation_is_the_last_full_checkpoints_and_new_parameters_evaluate_again() {
    let mut s = tiny("optimality");
    s.training.eval_every = 2;
    s.evaluation.episodes = 3;
    let mut t = trainer(&s, Method::Linear, 6);
    let out = t.run(Some(4), &mut |_| {}).unwrap();
    assert_eq!(out.curve.last().map(|p| p.episodes), Some(3));
    let (eval, records) = t.evaluate();
    assert_eq!(out.eval, eval);
    assert_eq!(
        serde_json::to_string(&out.eval_episodes).unwrap(),
        serde_json::to_string(&records).unwrap()
    );
    // Another run's parameters: the output evaluates them, not the kept checkpoint.
    let dir = std::env::temp_dir().join(format!("amcbf-full-eval-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut other = trainer(&s, Method::Linear, 7);
    other.run(Some(4), &mut |_| {}).unwrap();
    let path = dir.join("params.json");
    std::fs::write(&path, serde_json::to_string(&other.params_json()).unwrap()).unwrap();
    t.load_params(&path).unwrap();
    assert_eq!(t.output().eval, other.evaluate().0);
    assert_ne!(
        t.output().eval,
        out.eval,
        "seeds 6 and 7 evaluate alike; pick others"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_scenario_out_of_range_is_refused_naming_its_setting_not_a_panic() {
    for (what, change) in [
        (
            "training.policy_delay",
            (|s: &mut Scenario| s.training.policy_delay = 0) as fn(&mut Scenario),
        ),
        ("training.buffer_capacity", |s| {
            s.training.buffer_capacity = 1_000_000_000_000
        }),
        ("training.batch_size", |s| s.training.batch_size = 0),
    ] {
        let mut s = tiny("optimality");
        change(&mut s);
        let err = Trainer::new(RunConfig {
            scenario: s,
            method: Method::Amcbf,
            seed: 0,
        })
        .err()
        .unwrap_or_else(|| panic!("{what}: accepted"));
        assert!(err.to_string().contains(what), "{what}: {err}");
    }
}

/// The error of resuming `cfg` from the file `bytes` (written to `path`), as text.
fn refusal(cfg: &RunConfig, path: &Path, bytes: &[u8]) -> String {
    std::fs::write(path, bytes).unwrap();
    match Trainer::resume(cfg.clone(), path) {
        Ok(_) => panic!("a bad checkpoint was resumed"),
        Err(e) => e.to_string(),
    }
}

/// Every way a checkpoint can be bad is refused with the file and what is wrong: truncated, a
/// byte flipped in the header or the tensors, an unknown format version, another run's or other
/// settings', an old JSON checkpoint, and any single flipped byte at all. The good file resumes.
#[test]
fn a_bad_checkpoint_is_refused_naming_the_file_and_the_fault() {
    let s = tiny("optimality");
    let cfg = RunConfig {
        scenario: s.clone(),
        method: Method::Amcbf,
        seed: 3,
    };
    let dir = std::env::temp_dir().join(format!("amcbf-ddpg-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good_path = dir.join("good.safetensors");
    let mut t = Trainer::new(cfg.clone()).unwrap();
    t.train(3, &mut |_| {}).unwrap();
    assert!(
        t.output().updates > 0,
        "the optimisers have moments to check"
    );
    t.save_checkpoint(&good_path).unwrap();
    let good = std::fs::read(&good_path).unwrap();
    let path = dir.join("bad.safetensors");
    let named = |m: &str| assert!(m.contains("bad.safetensors"), "no file named: {m}");

    let m = refusal(&cfg, &path, &good[..good.len() / 2]);
    named(&m);
    assert!(m.contains("not a whole safetensors file"), "{m}");
    let m = refusal(&cfg, &path, &[]);
    assert!(m.contains("not a whole safetensors file"), "{m}");

    // A digit of the episode count in the header, and a byte in the middle of the tensors.
    let find = |pattern: &[u8]| good.windows(pattern.len()).position(|w| w == pattern);
    let at = find(br#"\"episode\":3"#).expect("the header's episode") + 12;
    let mut flipped = good.clone();
    flipped[at] = b'2';
    let m = refusal(&cfg, &path, &flipped);
    assert!(m.contains("checksum"), "{m}");
    let header_end = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let mut flipped = good.clone();
    flipped[(header_end + good.len()) / 2] ^= 0x10;
    let m = refusal(&cfg, &path, &flipped);
    named(&m);
    assert!(
        m.contains("checksum") && m.contains("changed or damaged"),
        "{m}"
    );

    let version = format!(r#"\"format_version\":{}"#, amcbf_ddpg::RUN_STATE_VERSION);
    let at = find(version.as_bytes()).expect("the header's version") + version.len() - 1;
    let mut other = good.clone();
    other[at] = b'9';
    let m = refusal(&cfg, &path, &other);
    assert!(
        m.contains("format_version 9")
            && m.contains(&format!("reads {}", amcbf_ddpg::RUN_STATE_VERSION)),
        "{m}"
    );

    let m = refusal(
        &cfg,
        &path,
        br#"{"format_version":2,"name":"optimality/amcbf/seed-3"}"#,
    );
    assert!(m.contains("JSON checkpoint of an earlier version"), "{m}");

    // Another method, seed or setting: the same file, refused for the run it is given to.
    for other in [
        RunConfig {
            method: Method::AmcbfH0,
            ..cfg.clone()
        },
        RunConfig {
            seed: 4,
            ..cfg.clone()
        },
        RunConfig {
            scenario: {
                let mut s = s.clone();
                s.training.gamma = 0.95;
                s
            },
            ..cfg.clone()
        },
    ] {
        let m = refusal(&other, &path, &good);
        assert!(
            m.contains("a checkpoint of run optimality/amcbf/seed-3"),
            "{m}"
        );
    }

    // Any one flipped byte anywhere: refused, never a panic, never a resume.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for _ in 0..200 {
        let mut flipped = good.clone();
        let i = rng.random_range(0..flipped.len());
        flipped[i] ^= 1 << rng.random_range(0..8);
        let m = refusal(&cfg, &path, &flipped);
        named(&m);
    }

    let resumed = Trainer::resume(cfg, &good_path).unwrap();
    assert_eq!(resumed.episodes_done(), 3);
    std::fs::remove_dir_all(&dir).unwrap();
}
