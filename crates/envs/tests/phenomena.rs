//! The paper's Fig. 1 phenomena with the nominal controller and the linear CBF, from real runs.

use std::path::Path;

use amcbf_envs::{evaluate, nominal_action, Limits, Scenario};

fn load(name: &str) -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenarios/{name}.toml")),
    )
    .unwrap()
}

fn nominal(s: &Scenario) -> amcbf_envs::EvalMetrics {
    let kappa = s.linear_class_k().unwrap();
    evaluate(s, &kappa, &mut |state, _| nominal_action(s, state)).0
}

#[test]
fn stability_traps_the_goal_seeking_cbf_controller() {
    let mut s = load("stability");
    s.evaluation.episodes = 100;
    let m = nominal(&s);
    eprintln!("stability, nominal + linear CBF: {m:?}");
    assert!(m.stuck_rate >= 0.8, "stuck rate {}", m.stuck_rate);
    assert_eq!(m.collision_rate, 0.0);
}

#[test]
fn optimality_has_no_collision_over_100_episodes() {
    let mut s = load("optimality");
    s.evaluation.episodes = 100;
    let m = nominal(&s);
    eprintln!("optimality, nominal + linear CBF: {m:?}");
    assert_eq!(m.collision_rate, 0.0);
    assert!(m.min_barrier >= -1e-6, "min h {}", m.min_barrier);
}

#[test]
fn feasibility_baseline_meets_infeasibility_and_a_generous_limit_does_not() {
    let s = load("feasibility");
    let m = nominal(&s);
    eprintln!("feasibility, u_max = 1: {m:?}");
    assert!(m.infeasible_steps > 0.0 && m.infeasible_rate > 0.5, "{m:?}");
    let mut generous = s.clone();
    generous.system.limits = Limits {
        bounds: None,
        norm: Some(10.0),
    };
    let g = nominal(&generous);
    eprintln!("feasibility, u_max = 10: {g:?}");
    assert_eq!(g.infeasible_steps, 0.0, "{g:?}");
}
