//! `cargo xtask bench`: medians of the real code paths, printed as a table and written as
//! `{"rows": [{"name", "median_us", "min_us", "max_us", "runs"}]}` (the throughput rows add
//! `steps_per_s`; the `train.update_amcbf.<phase>` rows are means, with min = max = mean; the
//! `<update>.floor_ratio` rows add `ratio`, the environment step over the update's floor).

use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use amcbf_ddpg::{Method, Phase, RunConfig, Trainer};
use amcbf_envs::{SafetyFilter, Scenario};
use amcbf_nets::{ActionLimits, Actor, ClassK, ClassKNet, Critic, Params};
use amcbf_qp::{Backend, BatchLayer, Par, QpLayer, QpProblem, QpReplay, QpSettings, Relaxation};
use amcbf_tape::perf::{log_products, ProductReplay, ProductShape};
use amcbf_tape::{Mat, Tape};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
use rand::rngs::StdRng;
use rand::SeedableRng;
use serde::Serialize;

#[derive(Serialize)]
struct Row {
    name: String,
    median_us: f64,
    min_us: f64,
    max_us: f64,
    runs: usize,
    /// For the throughput rows: environment steps per second at the median.
    #[serde(skip_serializing_if = "Option::is_none")]
    steps_per_s: Option<f64>,
    /// For the `floor_ratio` rows: the environment step's median time over the update's floor.
    #[serde(skip_serializing_if = "Option::is_none")]
    ratio: Option<f64>,
}

struct Bench<'a> {
    quick: bool,
    only: &'a str,
    rows: Vec<Row>,
}

impl Bench<'_> {
    fn row(&mut self, name: &str, f: impl FnMut()) {
        self.row_per(name, 1, f);
    }

    /// [`Bench::row`] for an `f` that does `count` units of work: the row is per unit.
    fn row_per(&mut self, name: &str, count: usize, f: impl FnMut()) {
        if name.starts_with(self.only) {
            self.rows.push(measure(name, self.quick, count, f));
        }
    }
}

impl Row {
    /// The row of per-call times `samples` (in microseconds), printed as a table line.
    fn from_samples(name: &str, mut samples: Vec<f64>) -> Self {
        samples.sort_by(f64::total_cmp);
        let runs = samples.len();
        let row = Row {
            name: name.to_string(),
            median_us: samples[runs / 2],
            min_us: samples[0],
            max_us: samples[runs - 1],
            runs,
            steps_per_s: None,
            ratio: None,
        };
        println!(
            "{:<40} {:>12.3} {:>12.3} {:>12.3}",
            row.name, row.median_us, row.min_us, row.max_us
        );
        row
    }
}

/// Times `f` (which does `count` units of work): `runs` samples, each the mean per unit over
/// enough calls to last about `sample_ms`. The number of calls is set from the third call, so
/// that a slow first call (cold caches, first allocations) cannot leave each sample one call.
fn measure(name: &str, quick: bool, count: usize, mut f: impl FnMut()) -> Row {
    let (runs, sample_ms) = if quick { (5, 20.0) } else { (21, 60.0) };
    f();
    f();
    let start = Instant::now();
    f();
    let once = start.elapsed().as_secs_f64().max(1e-9);
    let iters = ((sample_ms / 1e3) / once).clamp(1.0, 1e6) as usize;
    let samples: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..iters {
                f();
            }
            t.elapsed().as_secs_f64() * 1e6 / (iters * count.max(1)) as f64
        })
        .collect();
    Row::from_samples(name, samples)
}

/// The first-order car's CBF-QP with an active obstacle row in the box `[-1, 1]^3`
/// (the reference instance `box_active`).
fn filter_problem() -> QpProblem {
    let g = Mat::from_fn(1, 3, |_, j| if j < 2 { -1.0 } else { 0.0 });
    QpProblem::filter(&[0.5, 0.2, -0.1], g, vec![-1.2])
        .and_then(|p| p.with_box(vec![-1.0; 3], vec![1.0; 3]))
        .expect("static instance is valid")
}

/// An infeasible CBF-QP of the second-order car's kind: `||u|| <= 1`, an obstacle row that
/// asks for more than the ball holds, four wall rows with room.
fn infeasible_problem() -> QpProblem {
    let g = Mat::from_fn(5, 3, |i, j| match (i, j) {
        (0, 0) => -1.5,
        (0, 1) => -1.0,
        (1, 0) | (3, 1) => 1.0,
        (2, 0) | (4, 1) => -1.0,
        (_, 2) => 0.1 * i as f64,
        _ => 0.0,
    });
    QpProblem::filter(&[0.5, 0.2, -0.1], g, vec![-4.7, 2.0, 2.0, 2.0, 2.0])
        .and_then(|p| p.with_norm_bound(1.0))
        .expect("static instance is valid")
}

/// A new Clarabel solver built and solved for the filter instance, as a user of Clarabel alone
/// would: the baseline the layer's forward is held to.
fn clarabel_bare() {
    let p = CscMatrix::new(3, 3, vec![0, 1, 2, 3], vec![0, 1, 2], vec![2.0, 2.0, 2.0]);
    let q = [-1.0, -0.4, 0.2];
    // Rows: the CBF row, then u <= 1, then -u <= 1.
    let a = CscMatrix::new(
        7,
        3,
        vec![0, 3, 6, 8],
        vec![0, 1, 4, 0, 2, 5, 3, 6],
        vec![-1.0, 1.0, -1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
    );
    let b = [-1.2, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .expect("valid settings");
    let cones = [SupportedConeT::NonnegativeConeT(7)];
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).expect("valid problem");
    solver.solve();
    black_box(&solver.solution.x);
}

fn batch(n: usize) -> Vec<QpProblem> {
    (0..n)
        .map(|k| {
            let t = k as f64 / n as f64;
            let g = Mat::from_fn(1, 3, |_, j| [-1.0 + 0.3 * t, -1.0, 0.2 * t][j]);
            QpProblem::filter(&[0.5 - t, 0.2 + t, -0.1], g, vec![-1.2 + 0.5 * t])
                .and_then(|p| p.with_box(vec![-1.0; 3], vec![1.0; 3]))
                .expect("static instance is valid")
        })
        .collect()
}

/// The tape's MLP round, shared with `crates/tape/examples/mlp_bench.rs` (which runs it under
/// the system allocator).
#[path = "../../../crates/tape/examples/mlp_bench.rs"]
mod mlp_bench;
mod study;

/// Actor, critic and class-K forward+backward on a batch of 64 (the paper's sizes).
fn nets_rows(b: &mut Bench) {
    let mut rng = StdRng::seed_from_u64(0);
    let obs_dim = 8;
    let actor = Actor::new(
        obs_dim,
        &[128, 64],
        ActionLimits::Box {
            lower: vec![-1.0; 3],
            upper: vec![1.0; 3],
        },
        &mut rng,
    )
    .expect("valid sizes");
    let critic = Critic::new(obs_dim, 3, &[128, 64], &mut rng).expect("valid sizes");
    let kappa = ClassKNet::paper(&mut rng);
    let obs = Mat::from_fn(obs_dim, 64, |i, j| ((i * 7 + j) % 11) as f64 / 11.0 - 0.5);
    let act = Mat::from_fn(3, 64, |i, j| ((i + j) % 5) as f64 / 5.0 - 0.5);
    let z = Mat::from_fn(1, 64, |_, j| j as f64 / 16.0 - 2.0);
    // On a kept tape, cleared each round and its gradients recycled, as the trainer runs them.
    let mut tape = Tape::new();
    b.row("nets.actor_forward_backward_batch64", || {
        tape.clear();
        let vars = actor.bind(&mut tape);
        let o = tape.constant_from(obs.as_ref());
        let u = actor.forward(&mut tape, &vars, o);
        let loss = tape.sum(u);
        tape.recycle(black_box(tape.backward(loss)));
    });
    b.row("nets.critic_forward_backward_batch64", || {
        tape.clear();
        let vars = critic.bind(&mut tape);
        let (o, a) = (
            tape.constant_from(obs.as_ref()),
            tape.leaf_from(act.as_ref()),
        );
        let q = critic.forward(&mut tape, &vars, o, a);
        let loss = tape.sum(q);
        tape.recycle(black_box(tape.backward(loss)));
    });
    b.row("nets.class_k_with_derivative_batch64", || {
        tape.clear();
        let vars = kappa.bind(&mut tape);
        let zv = tape.leaf_from(z.as_ref());
        let (k, kz) = kappa.eval_with_derivative(&mut tape, &vars, zv);
        let s = tape.add(k, kz);
        let loss = tape.sum(s);
        tape.recycle(black_box(tape.backward(loss)));
    });
}

/// The committed scenario `scenarios/{name}.toml` with its learner's products in `f64`: every
/// row without an `_f32` suffix multiplies in `f64` (the scenarios themselves are `f32` since
/// 2026-12-22), so that the rows stay comparable across sittings.
fn scenario_f64(name: &str) -> anyhow::Result<Scenario> {
    let path = crate::workspace::project_root().join(format!("scenarios/{name}.toml"));
    let mut s = Scenario::load(&path).map_err(|e| anyhow::anyhow!("{e}"))?;
    s.training.products = amcbf_envs::Products::F64;
    Ok(s)
}

/// The safety filter and the trainer's update on the optimality scenario.
fn train_rows(b: &mut Bench) -> anyhow::Result<()> {
    // The `_f32` rows take the same scenario with `training.products = "f32"`.
    let s = scenario_f64("optimality")?;
    let mut s32 = s.clone();
    s32.training.products = amcbf_envs::Products::F32;
    let mut filter = SafetyFilter::new(&s);
    let linear = s.linear_class_k()?;
    let learned = s.class_k_networks(&mut StdRng::seed_from_u64(0))?;
    let (x, u) = ([-0.3, -0.3, 0.7], [0.9, 0.1, 0.2]);
    b.row("filter.step", || {
        black_box(filter.filter(&x, &u, &linear));
    });
    b.row("filter.step_learned_kappa", || {
        black_box(filter.filter(&x, &u, &learned));
    });
    // One environment step as the Python environments take it (`amcbf.envs`, filter `linear`):
    // the filter, then the world's step, on random actions, episodes reset as they end.
    let mut env = amcbf_envs::Env::new(&s);
    let mut rng = StdRng::seed_from_u64(0);
    let actions: Vec<[f64; 3]> = (0..1024)
        .map(|_| std::array::from_fn(|_| rand::Rng::random_range(&mut rng, -1.0..1.0)))
        .collect();
    let mut episode = 1000;
    env.reset(episode);
    filter.set_obstacles(env.obstacles());
    b.row_per("envs.filtered_step", actions.len(), || {
        for a in &actions {
            let f = filter.filter(&env.state().x, a, &linear);
            if env.step(&f.u).end.is_some() {
                episode += 1;
                env.reset(episode);
                filter.set_obstacles(env.obstacles());
            }
        }
    });
    for (s, method, name) in [
        (&s, Method::Amcbf, "train.update_amcbf"),
        (&s, Method::Linear, "train.update_linear"),
        (&s, Method::AmcbfH0, "train.update_amcbf_h0"),
        (&s32, Method::Amcbf, "train.update_amcbf_f32"),
        (&s32, Method::Linear, "train.update_linear_f32"),
    ] {
        if !name.starts_with(b.only) {
            continue;
        }
        // Fill the replay buffer without updating, then time whole policy cycles (the critics
        // update every call, the policy every `policy_delay` calls), per update.
        let mut t = trainer(s, method, usize::MAX / 2)?;
        t.train(2, &mut |_| {}).unwrap();
        let cycle = s.training.policy_delay;
        b.row_per(name, cycle, || {
            for _ in 0..cycle {
                t.update();
            }
        });
        update_breakdown(b, &mut t, name);
        floor_rows(b, &mut t, name, cycle);
    }
    trained_in_rows(b)?;
    for (s, method, name) in [
        (&s, Method::Linear, "train.env_steps_per_s_linear"),
        (&s, Method::Amcbf, "train.env_steps_per_s_amcbf"),
        (&s32, Method::Linear, "train.env_steps_per_s_linear_f32"),
        (&s32, Method::Amcbf, "train.env_steps_per_s_amcbf_f32"),
    ] {
        if name.starts_with(b.only) {
            throughput(b, s, method, name)?;
        }
    }
    for (method, tag) in [(Method::Linear, "linear"), (Method::Amcbf, "amcbf")] {
        floor_ratio(b, &s32, method, &format!("train.update_{tag}_f32"))?;
    }
    Ok(())
}

/// The update on stability and feasibility, the experiments that take most of a study's time:
/// after some episodes of real training (the actor no longer random, so the filter's rows are
/// active as they are in a run), whole policy cycles per update, and where they go.
fn trained_in_rows(b: &mut Bench) -> anyhow::Result<()> {
    for experiment in ["stability", "feasibility"] {
        for (method, tag) in [(Method::Amcbf, "amcbf"), (Method::Linear, "linear")] {
            let name = format!("train.update_{tag}_{experiment}");
            if !name.starts_with(b.only) {
                continue;
            }
            let s = scenario_f64(experiment)?;
            let mut t = trainer(&s, method, s.training.warmup_steps)?;
            t.train(if b.quick { 8 } else { 30 }, &mut |_| {}).unwrap();
            let cycle = s.training.policy_delay;
            b.row_per(&name, cycle, || {
                for _ in 0..cycle {
                    t.update();
                }
            });
            update_breakdown(b, &mut t, &name);
            floor_rows(b, &mut t, &name, cycle);
        }
    }
    Ok(())
}

/// A trainer (seed 0) on `s` with `warmup_steps` before the first update and no evaluation
/// episodes, so that only training is timed.
fn trainer(s: &Scenario, method: Method, warmup_steps: usize) -> anyhow::Result<Trainer> {
    let mut scenario = s.clone();
    scenario.training.warmup_steps = warmup_steps;
    scenario.training.eval_every = 0;
    Ok(Trainer::new(RunConfig {
        scenario,
        method,
        seed: 0,
    })?)
}

/// Where an update's time goes, as rows `<name>.<phase>`: the mean of each phase over many
/// updates (policy steps come every `policy_delay` updates, so the phases add up to the mean
/// update).
fn update_breakdown(b: &mut Bench, t: &mut Trainer, name: &str) {
    let n = if b.quick { 20 } else { 400 };
    let mut sums = [0.0; 5];
    for _ in 0..n {
        for (sum, (_, us)) in sums.iter_mut().zip(t.update_timed().phases()) {
            *sum += us;
        }
    }
    for (phase, total) in Phase::ALL.into_iter().zip(sums) {
        let mean = total / n as f64;
        let name = format!("{name}.{}", phase.name());
        println!("{name:<40} {mean:>12.3} (mean of {n} updates)");
        b.rows.push(Row {
            name,
            median_us: mean,
            min_us: mean,
            max_us: mean,
            runs: n,
            steps_per_s: None,
            ratio: None,
        });
    }
}

/// The arithmetic of one policy cycle of a trainer's real updates, logged to be replayed alone:
/// its matrix products (one cycle) and its QP solves and backward passes (the next cycle).
struct Floor {
    products: ProductReplay,
    qp: QpReplay,
    counts: FloorCounts,
}

/// What a [`Floor`] holds, per cycle.
struct FloorCounts {
    products: usize,
    macs: usize,
    solves: usize,
    backwards: usize,
}

impl Floor {
    fn log(t: &mut Trainer, cycle: usize) -> Self {
        let mut cycle_of_updates = || {
            for _ in 0..cycle {
                t.update();
            }
        };
        let ((), shapes) = log_products(&mut cycle_of_updates);
        let ((), log) = amcbf_qp::log_qp(&mut cycle_of_updates);
        let counts = FloorCounts {
            products: shapes.len(),
            macs: shapes.iter().map(ProductShape::macs).sum(),
            solves: log.instances(),
            backwards: log.backwards(),
        };
        Self {
            products: ProductReplay::new(&shapes),
            qp: QpReplay::new(log, QpSettings::default()).expect("the default settings"),
            counts,
        }
    }
}

/// The arithmetic an update cannot avoid, alone, per update: rows `<name>.products_f64` and
/// `<name>.products_f32` (the matrix products of one policy cycle of `t`'s real updates, logged
/// by shape and layout, replayed on the tapes' own kernels without anything else), `<name>.qp_alone`
/// (every QP solve and backward pass of a cycle, logged with their data and replayed on the
/// layer) and `<name>.floor_f32`, the sum of the `f32` products and the QP work. No
/// implementation that does this arithmetic with these kernels updates faster.
fn floor_rows(b: &mut Bench, t: &mut Trainer, name: &str, cycle: usize) {
    let Floor {
        mut products,
        mut qp,
        counts,
    } = Floor::log(t, cycle);
    b.row_per(&format!("{name}.products_f64"), cycle, || {
        products.run_f64()
    });
    b.row_per(&format!("{name}.products_f32"), cycle, || {
        products.run_f32()
    });
    let per_update = |n: usize| n as f64 / cycle as f64;
    println!(
        "{:<40} ({:.1} products, {:.2} M multiply-adds per update)",
        "",
        per_update(counts.products),
        per_update(counts.macs) / 1e6
    );
    b.row_per(&format!("{name}.qp_alone"), cycle, || qp.run());
    println!(
        "{:<40} ({:.0} QP solves, {:.0} backward passes per update)",
        "",
        per_update(counts.solves),
        per_update(counts.backwards)
    );
    let find = |rows: &[Row], suffix: &str| {
        rows.iter()
            .find(|r| r.name == format!("{name}.{suffix}"))
            .map(|r| (r.median_us, r.min_us, r.max_us, r.runs))
    };
    if let (Some(p), Some(q)) = (find(&b.rows, "products_f32"), find(&b.rows, "qp_alone")) {
        let row = Row {
            name: format!("{name}.floor_f32"),
            median_us: p.0 + q.0,
            min_us: p.1 + q.1,
            max_us: p.2 + q.2,
            runs: p.3.min(q.3),
            steps_per_s: None,
            ratio: None,
        };
        println!(
            "{:<40} {:>12.3} {:>12.3} {:>12.3}",
            row.name, row.median_us, row.min_us, row.max_us
        );
        b.rows.push(row);
    }
}

/// `<update>.floor_ratio`: a whole environment step of a real training loop (one update per
/// step) over its floor, measured in alternation so that both see the same machine: rounds of
/// one training episode (time per step), then the floor of that trainer's own updates (their
/// `f32` products and QP work, logged from a policy cycle and replayed alone) for about as long.
/// The row's `ratio` is the median of the rounds' ratios; `median_us` is the step's median time.
fn floor_ratio(b: &mut Bench, s: &Scenario, method: Method, update: &str) -> anyhow::Result<()> {
    let name = format!("{update}.floor_ratio");
    if !name.starts_with(b.only) {
        return Ok(());
    }
    let mut t = trainer(s, method, 64)?;
    t.train(1, &mut |_| {})?;
    let cycle = s.training.policy_delay;
    let Floor {
        mut products,
        mut qp,
        ..
    } = Floor::log(&mut t, cycle);
    let rounds = if b.quick { 3 } else { 9 };
    let (mut steps_us, mut ratios) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        let (t0, mut steps) = (Instant::now(), 0);
        t.train(1, &mut |p| steps += p.last.steps)?;
        let elapsed = t0.elapsed().as_secs_f64();
        let step_us = elapsed * 1e6 / steps.max(1) as f64;
        let (t0, mut cycles) = (Instant::now(), 0);
        while t0.elapsed().as_secs_f64() < elapsed.min(0.5) || cycles < 3 {
            products.run_f32();
            qp.run();
            cycles += 1;
        }
        let floor_us = t0.elapsed().as_secs_f64() * 1e6 / (cycles * cycle) as f64;
        steps_us.push(step_us);
        ratios.push(step_us / floor_us);
    }
    let mut sorted = ratios.clone();
    sorted.sort_by(f64::total_cmp);
    let mut row = Row::from_samples(&name, steps_us);
    row.ratio = Some(sorted[sorted.len() / 2]);
    println!(
        "{:<40} ({:.2}x the floor, {:.2}x..{:.2}x over {rounds} alternating rounds)",
        "",
        sorted[sorted.len() / 2],
        sorted[0],
        sorted[sorted.len() - 1]
    );
    b.rows.push(row);
    Ok(())
}

/// Environment steps per second of a real training loop with updates (one per step), after a
/// warm-up of whole episodes: the median over several episodes.
fn throughput(b: &mut Bench, s: &Scenario, method: Method, name: &str) -> anyhow::Result<()> {
    let mut t = trainer(s, method, 64)?;
    t.train(1, &mut |_| {}).unwrap();
    let episodes = if b.quick { 2 } else { 5 };
    let per_step: Vec<f64> = (0..episodes)
        .map(|_| {
            let t0 = Instant::now();
            let mut steps = 0;
            t.train(1, &mut |p| steps += p.last.steps).unwrap();
            t0.elapsed().as_secs_f64() * 1e6 / steps.max(1) as f64
        })
        .collect();
    let mut row = Row::from_samples(name, per_step);
    row.steps_per_s = Some(1e6 / row.median_us);
    println!(
        "{:<40} ({:.0} env steps/s with updates)",
        "",
        1e6 / row.median_us
    );
    b.rows.push(row);
    Ok(())
}

pub(crate) fn run(quick: bool, only: &str, path: &Path, study: &Path) -> anyhow::Result<()> {
    println!(
        "{:<40} {:>12} {:>12} {:>12}",
        "name", "median_us", "min_us", "max_us"
    );
    let mut b = Bench {
        quick,
        only,
        rows: Vec::new(),
    };
    qp_rows(&mut b)?;
    batch_rows(&mut b)?;
    tape_rows(&mut b);

    nets_rows(&mut b);
    train_rows(&mut b)?;
    if study::wanted(&b) {
        study::study_rows(&mut b, study)?;
    }

    let json = serde_json::to_string_pretty(&serde_json::json!({ "rows": b.rows }))?;
    crate::output::write_atomic(path, &json)?;
    println!("wrote {}", path.display());
    Ok(())
}

/// The QP layer on one problem: Clarabel bare and through the layer, the fast path, the
/// relaxed problem, and the crate's README call.
fn qp_rows(b: &mut Bench) -> anyhow::Result<()> {
    let problem = filter_problem();
    let grad = [1.0, 1.0, 1.0];
    b.row("qp.clarabel_bare", clarabel_bare);
    let mut clarabel = QpLayer::new(QpSettings {
        backend: Backend::Clarabel,
        ..QpSettings::default()
    })?;
    b.row("qp.layer_forward_clarabel", || {
        black_box(clarabel.solve(black_box(&problem)));
    });
    let sol = clarabel.solve(&problem);
    b.row("qp.layer_backward", || {
        black_box(clarabel.backward(black_box(&problem), &sol, &grad));
    });
    let mut fast = QpLayer::new(QpSettings {
        backend: Backend::Fast,
        ..QpSettings::default()
    })?;
    b.row("qp.layer_forward_fast", || {
        black_box(fast.solve(black_box(&problem)));
    });
    b.row("qp.layer_forward_backward_fast", || {
        let s = fast.solve(black_box(&problem));
        black_box(fast.backward(&problem, &s, &grad));
    });
    // An infeasible step of the second-order car's filter: the norm-bounded input, one CBF row
    // it cannot meet and four wall rows; its relaxed problem (a slack on every row), solved
    // and differentiated on the fast path and by Clarabel.
    let infeasible = infeasible_problem();
    let relax = Relaxation::default();
    let mut relaxed = QpLayer::default();
    for (layer, name) in [
        (&mut relaxed, "qp.relaxed_norm_forward_backward_fast"),
        (&mut clarabel, "qp.relaxed_norm_forward_backward_clarabel"),
    ] {
        b.row(name, || {
            let s = layer.solve_relaxed(black_box(&infeasible), &relax);
            black_box(layer.backward(&infeasible, &s, &grad));
        });
    }
    // As the crate's README calls it: build and validate the problem, solve, differentiate.
    let mut user = QpLayer::default();
    b.row("qp.api_construct_solve_backward", || {
        let p = filter_problem();
        let s = user.solve(black_box(&p));
        black_box(user.backward(&p, &s, &grad));
    });
    Ok(())
}

/// The QP layer on batches of 64 and 1,024 problems, on one and two threads.
fn batch_rows(b: &mut Bench) -> anyhow::Result<()> {
    let grad = [1.0, 1.0, 1.0];
    let problems = batch(64);
    let grads: Vec<Vec<f64>> = (0..64).map(|_| grad.to_vec()).collect();
    let clarabel_settings = QpSettings {
        backend: Backend::Clarabel,
        ..QpSettings::default()
    };
    for (threads, settings, name) in [
        (
            1,
            QpSettings::default(),
            "qp.batch64_forward_backward_1thread",
        ),
        (
            2,
            QpSettings::default(),
            "qp.batch64_forward_backward_2threads",
        ),
        (
            1,
            clarabel_settings.clone(),
            "qp.batch64_forward_backward_clarabel_1thread",
        ),
        (
            2,
            clarabel_settings,
            "qp.batch64_forward_backward_clarabel_2threads",
        ),
    ] {
        let layer = Arc::new(BatchLayer::new(settings, Par::threads(threads))?);
        b.row(name, || {
            let s = layer.solve(&problems, None);
            black_box(layer.backward(&problems, &s, &grads));
        });
    }
    // A fast-path batch large enough for the pool (above PARALLEL_MIN_WORK_US).
    let large = batch(1024);
    let large_grads: Vec<Vec<f64>> = (0..1024).map(|_| grad.to_vec()).collect();
    for (threads, name) in [
        (1, "qp.batch1024_forward_backward_1thread"),
        (2, "qp.batch1024_forward_backward_2threads"),
    ] {
        let layer = BatchLayer::new(QpSettings::default(), Par::threads(threads))?;
        b.row(name, || {
            let s = layer.solve(&large, None);
            black_box(layer.backward(&large, &s, &large_grads));
        });
    }
    Ok(())
}

/// The tape: an MLP's forward and backward pass, in f64 and with f32 products.
fn tape_rows(b: &mut Bench) {
    let (params, x) = mlp_bench::inputs();
    let mut tape = Tape::new();
    let mut sink = 0.0;
    b.row("tape.mlp_forward_backward_batch64", || {
        mlp_bench::round(&mut tape, &params, &x, &mut sink)
    });
    let mut tape32 = Tape::new().with_products(amcbf_tape::Products::F32);
    b.row("tape.mlp_forward_backward_batch64_f32", || {
        mlp_bench::round(&mut tape32, &params, &x, &mut sink)
    });
    black_box(sink);
}

/// The arguments of `bench`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Fewer repetitions, for a quick look.
    #[arg(long)]
    pub(crate) quick: bool,
    /// Where to write the JSON table (default: results/bench.json).
    #[arg(long)]
    pub(crate) json: Option<std::path::PathBuf>,
    /// Only rows whose name starts with this prefix.
    #[arg(long)]
    pub(crate) only: Option<String>,
    /// The study whose `timings.json` the `study.` rows compare with the floor of its updates
    /// (default: the committed default study, docs/results/default).
    #[arg(long)]
    pub(crate) study: Option<std::path::PathBuf>,
}

/// The `bench` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    let root = crate::workspace::project_root();
    let path = args.json.unwrap_or_else(|| root.join("results/bench.json"));
    let study = args
        .study
        .unwrap_or_else(|| root.join("docs/results/default"));
    run(
        args.quick,
        args.only.as_deref().unwrap_or(""),
        &path,
        &study,
    )?;
    Ok(true)
}
