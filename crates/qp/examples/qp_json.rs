//! Solves and differentiates QP instances given as JSON (the form of the cvxpylayers reference
//! vectors) and prints the results as JSON.
//!
//! ```text
//! cargo run --release -p amcbf-qp --example qp_json -- FILE [--backend auto|clarabel|fast]
//! ```
//!
//! Input: `{"instances": [{"name", "Q", "q", "G", "h", "lower", "upper", "norm_bound", "grad_u"}]}`
//! with `null` for absent parts. Output: `{"results": [{"name", "status", "u", "grad": {"Q",
//! "Q_sym", "q", "G", "h", "lower", "upper", "norm_bound"}}]}`, `grad` being the gradient of
//! `grad_u^T u*`.

use std::process::ExitCode;

use amcbf_qp::{Backend, QpLayer, QpProblem, QpSettings};
use faer::Mat;
use serde::Deserialize;
use serde_json::{json, Value};

#[derive(Deserialize)]
#[allow(non_snake_case)]
struct Instance {
    name: String,
    Q: Vec<Vec<f64>>,
    q: Vec<f64>,
    G: Option<Vec<Vec<f64>>>,
    h: Option<Vec<f64>>,
    lower: Option<Vec<f64>>,
    upper: Option<Vec<f64>>,
    norm_bound: Option<f64>,
    grad_u: Vec<f64>,
}

#[derive(Deserialize)]
struct File {
    instances: Vec<Instance>,
}

fn matrix(rows: &[Vec<f64>], cols: usize, what: &str) -> Result<Mat<f64>, String> {
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != cols) {
        return Err(format!(
            "{what} row {i} has {} entries, expected {cols}",
            r.len()
        ));
    }
    Ok(Mat::from_fn(rows.len(), cols, |i, j| rows[i][j]))
}

fn to_rows(m: &Mat<f64>) -> Value {
    json!((0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>())
        .collect::<Vec<_>>())
}

fn run(path: &str, backend: Backend) -> Result<Value, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let file: File = serde_json::from_str(&text).map_err(|e| format!("{path}: {e}"))?;
    let mut layer = QpLayer::new(QpSettings {
        backend,
        ..QpSettings::default()
    })
    .map_err(|e| e.to_string())?;
    let mut results = Vec::new();
    for (k, inst) in file.instances.into_iter().enumerate() {
        let at = format!("{path}: instance {k} ({})", inst.name);
        let n = inst.q.len();
        let q_mat = matrix(&inst.Q, n, "Q").map_err(|e| format!("{at}: {e}"))?;
        let g =
            matrix(inst.G.as_deref().unwrap_or(&[]), n, "G").map_err(|e| format!("{at}: {e}"))?;
        let h = inst.h.unwrap_or_default();
        let problem =
            QpProblem::from_parts(q_mat, inst.q, g, h, inst.lower, inst.upper, inst.norm_bound)
                .map_err(|e| format!("{at}: {e}"))?;
        if inst.grad_u.len() != n {
            return Err(format!(
                "{at}: grad_u has {} entries, expected {n}",
                inst.grad_u.len()
            ));
        }
        let sol = layer.solve(&problem);
        let grad = layer.backward(&problem, &sol, &inst.grad_u);
        results.push(json!({
            "name": inst.name,
            "status": sol.status.as_str(),
            "u": sol.u,
            "grad": {
                "Q": to_rows(&grad.Q),
                "Q_sym": to_rows(&grad.Q_sym),
                "q": grad.q,
                "G": to_rows(&grad.G),
                "h": grad.h,
                "lower": grad.lower,
                "upper": grad.upper,
                "norm_bound": grad.norm_bound,
            },
        }));
    }
    Ok(json!({ "results": results }))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: qp_json FILE [--backend auto|clarabel|fast]";
    let (path, backend) = match args.as_slice() {
        [path] => (path, Backend::Auto),
        [path, flag, b] if flag == "--backend" => {
            let backend = match b.as_str() {
                "auto" => Backend::Auto,
                "clarabel" => Backend::Clarabel,
                "fast" => Backend::Fast,
                other => {
                    eprintln!("unknown backend '{other}'; {usage}");
                    return ExitCode::from(2);
                }
            };
            (path, backend)
        }
        _ => {
            eprintln!("{usage}");
            return ExitCode::from(2);
        }
    };
    match run(path, backend) {
        Ok(v) => {
            println!(
                "{}",
                serde_json::to_string_pretty(&v).expect("JSON values serialise")
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
