//! The layer against vectors from cvxpylayers 1.2.0 (a real peer library), on both backends.

use amcbf_qp::{Backend, QpLayer, QpProblem, QpSettings, QpStatus};
use faer::Mat;
use serde_json::Value;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn matrix(v: &Value) -> Mat<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(floats).collect();
    Mat::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn opt_floats(v: &Value) -> Option<Vec<f64>> {
    (!v.is_null()).then(|| floats(v))
}

#[test]
fn agrees_with_cvxpylayers_on_both_backends() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/cbf_qp_cvxpylayers.json"
    );
    let data: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let instances = data["instances"].as_array().unwrap();
    assert_eq!(instances.len(), 4);
    for backend in [Backend::Clarabel, Backend::Fast] {
        let mut layer = QpLayer::new(QpSettings {
            backend,
            ..QpSettings::default()
        })
        .unwrap();
        for inst in instances {
            let name = inst["name"].as_str().unwrap();
            let p = QpProblem::from_parts(
                matrix(&inst["Q"]),
                floats(&inst["q"]),
                matrix(&inst["G"]),
                floats(&inst["h"]),
                opt_floats(&inst["lower"]),
                opt_floats(&inst["upper"]),
                inst["norm_bound"].as_f64(),
            )
            .unwrap();
            let sol = layer.solve(&p);
            assert_eq!(sol.status, QpStatus::Solved, "{name} {backend:?}");
            let expected = &inst["expected"];
            for (a, b) in sol.u.iter().zip(floats(&expected["u"])) {
                assert!((a - b).abs() < 1e-6, "{name} {backend:?}: u {a} vs {b}");
            }
            let grad = layer.backward(&p, &sol, &floats(&inst["grad_u"]));
            let eg = &expected["grad"];
            for (a, b) in grad.q.iter().zip(floats(&eg["q"])) {
                assert!((a - b).abs() < 1e-5, "{name} {backend:?}: dq {a} vs {b}");
            }
            for (a, b) in grad.h.iter().zip(floats(&eg["h"])) {
                assert!((a - b).abs() < 1e-5, "{name} {backend:?}: dh {a} vs {b}");
            }
            let eg_g = matrix(&eg["G"]);
            for i in 0..eg_g.nrows() {
                for j in 0..eg_g.ncols() {
                    let (a, b) = (grad.G[(i, j)], eg_g[(i, j)]);
                    assert!(
                        (a - b).abs() < 1e-5,
                        "{name} {backend:?}: dG[{i}][{j}] {a} vs {b}"
                    );
                }
            }
        }
    }
}
