//! Random instances and finite-difference helpers shared by the QP tests.
#![allow(dead_code, non_snake_case)]

use amcbf_qp::{QpLayer, QpProblem, QpSettings, QpSolution};
use faer::Mat;
use rand::rngs::StdRng;
use rand::Rng;

/// The parts of an instance, as plain data (so that finite differences can perturb them).
#[derive(Clone, Debug)]
pub struct Parts {
    pub Q: Mat<f64>,
    pub q: Vec<f64>,
    pub G: Mat<f64>,
    pub h: Vec<f64>,
    pub bounds: Option<(Vec<f64>, Vec<f64>)>,
    pub r: Option<f64>,
}

impl Parts {
    pub fn problem(&self) -> QpProblem {
        let (l, u) = self
            .bounds
            .clone()
            .map_or((None, None), |(l, u)| (Some(l), Some(u)));
        QpProblem::from_parts(
            self.Q.clone(),
            self.q.clone(),
            self.G.clone(),
            self.h.clone(),
            l,
            u,
            self.r,
        )
        .unwrap()
    }
}

/// A random feasible instance: SPD `Q`, rows through a strictly interior point `u_f`, a box and a
/// norm ball containing `u_f` when asked.
pub fn random_feasible(
    rng: &mut StdRng,
    n: usize,
    m: usize,
    with_box: bool,
    with_norm: bool,
) -> Parts {
    let a = Mat::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
    let Q = Mat::from_fn(n, n, |i, j| {
        (0..n).map(|k| a[(i, k)] * a[(j, k)]).sum::<f64>() + if i == j { 0.5 } else { 0.0 }
    });
    let u_f: Vec<f64> = (0..n).map(|_| rng.random_range(-0.3..0.3)).collect();
    let q = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
    let G = Mat::from_fn(m, n, |_, _| rng.random_range(-1.0..1.0));
    let h = (0..m)
        .map(|i| (0..n).map(|j| G[(i, j)] * u_f[j]).sum::<f64>() + rng.random_range(0.05..1.0))
        .collect();
    let bounds = with_box.then(|| {
        let l = u_f.iter().map(|v| v - rng.random_range(0.2..1.0)).collect();
        let u = u_f.iter().map(|v| v + rng.random_range(0.2..1.0)).collect();
        (l, u)
    });
    let nf = u_f.iter().map(|v| v * v).sum::<f64>().sqrt();
    let r = with_norm.then(|| nf + rng.random_range(0.1..1.0));
    Parts {
        Q,
        q,
        G,
        h,
        bounds,
        r,
    }
}

/// `w^T u*` of a solve.
pub fn objective(layer: &mut QpLayer, parts: &Parts, w: &[f64]) -> f64 {
    let sol = layer.solve(&parts.problem());
    sol.u.iter().zip(w).map(|(a, b)| a * b).sum()
}

pub fn settings_clarabel() -> QpSettings {
    QpSettings {
        backend: amcbf_qp::Backend::Clarabel,
        ..QpSettings::default()
    }
}

/// KKT residuals of a solution: stationarity, primal and dual feasibility, complementarity.
pub fn kkt_residual(p: &QpProblem, s: &QpSolution) -> f64 {
    let n = p.n();
    let m = p.m();
    let mut worst = 0.0f64;
    let mut stat: Vec<f64> = (0..n)
        .map(|i| p.q()[i] + (0..n).map(|j| p.Q()[(i, j)] * s.u[j]).sum::<f64>())
        .collect();
    for i in 0..m {
        for j in 0..n {
            stat[j] += s.lambda[i] * p.G()[(i, j)];
        }
        let slack = p.h()[i] - (0..n).map(|j| p.G()[(i, j)] * s.u[j]).sum::<f64>();
        worst = worst
            .max((-slack).max(0.0))
            .max((s.lambda[i] * slack).abs())
            .max((-s.lambda[i]).max(0.0));
    }
    if let Some((l, u)) = p.bounds() {
        let (lu, ll) = (s.lambda_upper(p), s.lambda_lower(p));
        for j in 0..n {
            stat[j] += lu[j] - ll[j];
            let (su, sl) = (u[j] - s.u[j], s.u[j] - l[j]);
            worst = worst
                .max((-su).max(0.0))
                .max((-sl).max(0.0))
                .max((lu[j] * su).abs())
                .max((ll[j] * sl).abs());
        }
    }
    if let Some(r) = p.norm_bound() {
        for j in 0..n {
            stat[j] += s.mu * s.u[j];
        }
        let nu2 = s.u.iter().map(|v| v * v).sum::<f64>();
        worst = worst
            .max((nu2.sqrt() - r).max(0.0))
            .max((s.mu * 0.5 * (r * r - nu2)).abs())
            .max((-s.mu).max(0.0));
    }
    stat.iter().fold(worst, |a, v| a.max(v.abs()))
}
