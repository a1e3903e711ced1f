//! Task families (`[tasks]`): off by default and then exactly the scenario's own task; when on,
//! every reset draws a task, deterministically from its seed, whose start and goal are clear;
//! a pure turn moves obstacles, start, goal and headings together; bad families are refused
//! with their key named.

use std::path::{Path, PathBuf};

use amcbf_envs::{wrap_angle, Env, Scenario};

fn file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenarios/{name}.toml"))
}

fn with(name: &str, overrides: &[&str]) -> Scenario {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::load_with_overrides(&file(name), &o).unwrap()
}

/// Start pose, goal and obstacles `(c_x, c_y, r)` of the episode of `seed`.
fn reset(s: &Scenario, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<[f64; 3]>) {
    let mut env = Env::new(s);
    env.reset(seed);
    let obstacles = env
        .obstacles()
        .iter()
        .map(|o| [o.center[0], o.center[1], o.radius])
        .collect();
    (
        env.state().x[..3].to_vec(),
        env.state().goal.clone(),
        obstacles,
    )
}

#[test]
fn a_family_that_is_off_or_moves_nothing_is_the_scenarios_own_task() {
    for name in ["optimality", "stability", "feasibility"] {
        let s = with(name, &[]);
        let family = s
            .tasks
            .as_ref()
            .expect("every scenario file defines its family");
        assert!(
            !family.enabled,
            "{name}: the paper's single task by default"
        );
        let mut bare = s.clone();
        bare.tasks = None;
        // A family that moves nothing, as `--set tasks.enabled=true` makes on a variant file.
        let mut still = s.clone();
        still.tasks = Some(toml::from_str("enabled = true").unwrap());
        assert!(still.tasks.as_ref().unwrap().moves_nothing());
        for seed in [0, 7, 2000] {
            assert_eq!(reset(&s, seed), reset(&bare, seed), "{name}");
            assert_eq!(reset(&still, seed), reset(&bare, seed), "{name}");
        }
    }
}

#[test]
fn an_enabled_family_draws_a_clear_task_at_every_reset_deterministically() {
    for name in ["optimality", "stability", "feasibility"] {
        let s = with(name, &["tasks.enabled=true"]);
        let own = with(name, &[]);
        let clearance = s.tasks.as_ref().unwrap().clearance;
        let margin = s.filter.margin;
        let (a, inset) = (&s.arena, s.filter.wall_inset + clearance);
        let mut moved = 0;
        for seed in 0..200 {
            let (start, goal, obstacles) = reset(&s, seed);
            assert_eq!(
                reset(&s, seed),
                (start.clone(), goal.clone(), obstacles.clone())
            );
            assert_eq!(obstacles.len(), s.obstacles.len());
            moved += usize::from(reset(&own, seed).2 != obstacles);
            for p in [&start, &goal] {
                assert!(
                    p[0] > a.x[0] + inset && p[0] < a.x[1] - inset,
                    "{name} {seed}: {p:?}"
                );
                assert!(p[1] > a.y[0] + inset && p[1] < a.y[1] - inset);
                for o in &obstacles {
                    let d = (p[0] - o[0]).hypot(p[1] - o[1]) - (o[2] * o[2] + margin).sqrt();
                    assert!(d >= clearance, "{name} {seed}: {p:?} within {d} of {o:?}");
                }
            }
            for (o, base) in obstacles.iter().zip(&s.obstacles) {
                let ratio = o[2] / base.radius;
                assert!(
                    (0.85..=1.15).contains(&ratio),
                    "{name}: radius factor {ratio}"
                );
            }
        }
        assert_eq!(moved, 200, "{name}: every draw moves the obstacles");
    }
}

#[test]
fn a_quarter_turn_moves_obstacles_start_goal_and_headings_together() {
    let own = with("stability", &[]);
    let turned = with(
        "stability",
        &["tasks={rotation_degrees=[90.0, 90.0], obstacle_scale=[1.0, 1.0], clearance=0.0}"],
    );
    let turn = |p: &[f64]| {
        // About the arena's centre (0.5, 0.5).
        let (dx, dy) = (p[0] - 0.5, p[1] - 0.5);
        [0.5 - dy, 0.5 + dx]
    };
    for seed in [0, 1, 2000] {
        let (s0, g0, o0) = reset(&own, seed);
        let (s1, g1, o1) = reset(&turned, seed);
        for (a, b) in [(&s0, &s1), (&g0, &g1)] {
            let t = turn(a);
            assert!((t[0] - b[0]).abs() < 1e-12 && (t[1] - b[1]).abs() < 1e-12);
            let dh = wrap_angle(b[2] - a[2] - std::f64::consts::FRAC_PI_2);
            assert!(
                dh.abs() < 1e-12,
                "heading turned by {dh} more than 90 degrees"
            );
        }
        for (a, b) in o0.iter().zip(&o1) {
            let t = turn(a);
            assert!((t[0] - b[0]).abs() < 1e-12 && (t[1] - b[1]).abs() < 1e-12);
            assert_eq!(a[2], b[2]);
        }
    }
}

#[test]
fn bad_families_are_refused_naming_their_key() {
    let path = file("optimality");
    for (bad, key) in [
        (
            "tasks.rotation_degrees=[10.0, -10.0]",
            "tasks.rotation_degrees",
        ),
        (
            "tasks.rotation_degrees=[-400.0, 0.0]",
            "tasks.rotation_degrees",
        ),
        (
            "tasks.translation=[[0.0, 1.0], [1.0, 0.0]]",
            "tasks.translation",
        ),
        ("tasks.obstacle_shift=-0.1", "tasks.obstacle_shift"),
        ("tasks.obstacle_scale=[0.0, 1.0]", "tasks.obstacle_scale"),
        (
            "tasks.goal_heading_degrees=[5.0, 1.0]",
            "tasks.goal_heading_degrees",
        ),
        ("tasks.clearance=-1.0", "tasks.clearance"),
        ("tasks.clearance=nan", "tasks.clearance"),
        ("tasks.no_such_key=1", "no_such_key"),
        // No start in the arena is 3 clear of the obstacle and the walls.
        ("tasks.clearance=3.0", "keeps 0 % of its draws"),
    ] {
        let err = Scenario::load_with_overrides(&path, &[bad.to_string()])
            .expect_err(bad)
            .to_string();
        assert!(err.contains(key), "{bad}: {err}");
        assert!(err.contains("optimality.toml"), "{bad}: {err}");
    }
}
