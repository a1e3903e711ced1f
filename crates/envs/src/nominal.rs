use amcbf_dynamics::rotation;

use crate::env::EnvState;
use crate::features::wrap_angle;
use crate::scenario::{Scenario, SystemKind};

/// The classic goal-seeking controller (method `nominal`, paper Fig. 1): proportional on the
/// position and heading errors for the first-order car, PD for the second-order car; the world-
/// frame command is rotated into the car's frame (`u_xy = R(theta)^T v`). The safety filter then
/// keeps it safe.
pub fn nominal_action(scenario: &Scenario, state: &EnvState) -> Vec<f64> {
    let gains = &scenario.nominal;
    let (x, goal) = (&state.x, &state.goal);
    let (ex, ey) = (goal[0] - x[0], goal[1] - x[1]);
    let eth = wrap_angle(goal[2] - x[2]);
    let (world, tau) = match scenario.system.kind {
        SystemKind::FirstOrder => ([gains.kp * ex, gains.kp * ey], gains.k_theta * eth),
        SystemKind::SecondOrder => (
            [
                gains.kp * ex - gains.kd * x[3],
                gains.kp * ey - gains.kd * x[4],
            ],
            gains.k_theta * eth - gains.kd * x[5],
        ),
    };
    let r = rotation(x[2]);
    vec![
        r[0][0] * world[0] + r[1][0] * world[1],
        r[0][1] * world[0] + r[1][1] * world[1],
        tau,
    ]
}
