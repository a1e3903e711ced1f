//! The committed study's answers re-derived from their `per_seed` values by a second,
//! independent implementation of the decision rule, written here from the definitions:
//!
//! - the one-sided paired sign-flip test: under "no effect" each per-seed value
//!   `x = per_seed - threshold` is as likely to carry either sign, so
//!   `p = #{signs s : sum s_i |x_i| >= sum x_i} / 2^n` (for `greater`; `<=` for `less`), every
//!   one of the `2^n` sign vectors enumerated, zeros included (they change no sum, so they
//!   leave the ratio as it is);
//! - equivalence within a margin `m`: two one-sided tests, `x + m` greater and `x - m` less,
//!   `p = max` of the two;
//! - Holm over every test of the primary family: sorted ascending,
//!   `p_(i)* = max_{j <= i} min(1, (k - j + 1) p_(j))`;
//! - the verdict: `holds` if the claim's adjusted p is below alpha, else `worse` if the
//!   opposite test's is, else `equivalent` if the equivalence test's is, else `undecided`.
//!
//! It also checks that the bootstrap seed moves no p-value and no verdict.

use serde_json::Value;

/// Ties within this fraction of `sum |x|` count as reaching the observed sum.
const TIE: f64 = 1e-9;

mod common;

fn answers(bootstrap_seed: u64) -> Value {
    let o = common::xtask()
        .current_dir(common::root())
        .args(["answers", "--json", "--bootstrap-seed"])
        .arg(bootstrap_seed.to_string())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "answers failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// `sum_i s_i |x_i|` with `s_i = -1` where bit `i` of `signs` is set, `+1` elsewhere.
fn signed(x: &[f64], signs: u64) -> f64 {
    x.iter()
        .enumerate()
        .map(|(i, v)| {
            if signs >> i & 1 == 1 {
                -v.abs()
            } else {
                v.abs()
            }
        })
        .sum()
}

/// The exact one-sided sign-flip p of `x` (`greater`: large sums are evidence): every sign
/// pattern's sum formed and compared, the patterns of the first [`LOW`] values' signs once, then
/// each pattern of the rest's signs against all of those (so that no sum is built up step by
/// step, and up to 32 seeds stay a second or so).
fn sign_flip(x: &[f64], greater: bool) -> f64 {
    let n = x.len();
    assert!(n <= 32, "{n} seeds: too many to enumerate here");
    let observed: f64 = x.iter().sum();
    let scale: f64 = x.iter().map(|v| v.abs()).sum();
    let (low, high) = x.split_at(n.min(LOW));
    let low_sums: Vec<f64> = (0u64..1 << low.len()).map(|s| signed(low, s)).collect();
    let mut hits = 0u64;
    for signs in 0u64..1 << high.len() {
        let h = signed(high, signs);
        hits += if greater {
            let at_least = observed - TIE * scale - h;
            low_sums.iter().filter(|&&l| l >= at_least).count()
        } else {
            let at_most = observed + TIE * scale - h;
            low_sums.iter().filter(|&&l| l <= at_most).count()
        } as u64;
    }
    hits as f64 / 2f64.powi(n as i32)
}

/// The values whose sign patterns [`sign_flip`] forms once.
const LOW: usize = 16;

fn holm(p: &[f64]) -> Vec<f64> {
    let k = p.len();
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut adjusted = vec![0.0; k];
    let mut running: f64 = 0.0;
    for (j, &i) in order.iter().enumerate() {
        running = running.max(((k - j) as f64 * p[i]).min(1.0));
        adjusted[i] = running;
    }
    adjusted
}

fn f(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn every_primary_verdict_follows_from_per_seed_by_a_second_implementation() {
    let decided = answers(0x5eed_1a7e);
    let alpha = decided["alpha"].as_f64().unwrap();
    let mut primary: Vec<&Value> = Vec::new();
    let experiments = decided["experiments"].as_object().unwrap();
    assert_eq!(
        experiments.len(),
        3,
        "the committed study has three experiments"
    );
    for claims in experiments.values() {
        for c in claims.as_array().unwrap() {
            if c["family"] == "primary" {
                primary.push(c);
            }
        }
    }
    assert_eq!(primary.len(), 13);
    // Each claim's own tests, then the family's Holm correction.
    let mut tests: Vec<f64> = Vec::new();
    let mut owned: Vec<[Option<usize>; 3]> = Vec::new();
    for c in &primary {
        let threshold = c["threshold"].as_f64().unwrap();
        let x: Vec<f64> = c["per_seed"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() - threshold)
            .collect();
        let greater = match c["direction"].as_str().unwrap() {
            "greater" => true,
            "less" => false,
            d => panic!("direction {d}"),
        };
        let p = sign_flip(&x, greater);
        let q = sign_flip(&x, !greater);
        assert!(close(p, f(&c["p_value"]).unwrap()), "{}: p {p}", c["id"]);
        assert!(close(q, f(&c["p_opposite"]).unwrap()), "{}: q {q}", c["id"]);
        let differing = x.iter().filter(|v| **v != 0.0).count() as u64;
        assert_eq!(
            c["differing_seeds"].as_u64(),
            Some(differing),
            "{}",
            c["id"]
        );
        let mut mine = [Some(tests.len()), Some(tests.len() + 1), None];
        tests.extend([p, q]);
        if let Some(m) = f(&c["margin"]) {
            let up: Vec<f64> = x.iter().map(|v| v + m).collect();
            let down: Vec<f64> = x.iter().map(|v| v - m).collect();
            let e = sign_flip(&up, true).max(sign_flip(&down, false));
            assert!(
                close(e, f(&c["p_equivalence"]).unwrap()),
                "{}: e {e}",
                c["id"]
            );
            mine[2] = Some(tests.len());
            tests.push(e);
        } else {
            assert!(c["p_equivalence"].is_null());
        }
        owned.push(mine);
    }
    let adjusted = holm(&tests);
    let mut table = String::new();
    for (c, [p, q, e]) in primary.iter().zip(&owned) {
        let adj = |i: Option<usize>| i.map(|i| adjusted[i]);
        let (pa, qa, ea) = (adj(*p), adj(*q), adj(*e));
        assert!(
            close(pa.unwrap(), f(&c["p_adjusted"]).unwrap()),
            "{}",
            c["id"]
        );
        assert!(
            close(qa.unwrap(), f(&c["p_opposite_adjusted"]).unwrap()),
            "{}",
            c["id"]
        );
        if let Some(ea) = ea {
            assert!(
                close(ea, f(&c["p_equivalence_adjusted"]).unwrap()),
                "{}",
                c["id"]
            );
        }
        let verdict = if pa.unwrap() < alpha {
            "holds"
        } else if qa.unwrap() < alpha {
            "worse"
        } else if ea.is_some_and(|e| e < alpha) {
            "equivalent"
        } else {
            "undecided"
        };
        assert_eq!(c["verdict"].as_str(), Some(verdict), "{}", c["id"]);
        table.push_str(&format!(
            "{} {verdict} p {:.4} adjusted {:.4}\n",
            c["id"],
            f(&c["p_value"]).unwrap(),
            pa.unwrap()
        ));
    }
    println!("{table}");
}

#[test]
fn the_bootstrap_seed_moves_no_p_value_and_no_verdict() {
    let strip = |v: &Value| -> Vec<Value> {
        let mut out = Vec::new();
        for claims in v["experiments"].as_object().unwrap().values() {
            for c in claims.as_array().unwrap() {
                let mut c = c.clone();
                let o = c.as_object_mut().unwrap();
                // The interval and the evidence that quotes it are descriptive and may move.
                o.remove("interval");
                o.remove("evidence");
                out.push(c);
            }
        }
        out
    };
    let base = answers(0x5eed_1a7e);
    let mut intervals_moved = false;
    for seed in [1, 2, 99] {
        let other = answers(seed);
        assert_eq!(strip(&base), strip(&other), "bootstrap seed {seed}");
        intervals_moved |= base != other;
    }
    // The seed does reach the intervals: the comparison above is not vacuous.
    assert!(intervals_moved);
}

/// The second implementation's sign-flip test on differences with a known answer, and against
/// a plain enumeration of every pattern where the split one crosses its [`LOW`] boundary.
#[test]
fn the_second_sign_flip_test_on_known_answers() {
    assert_eq!(sign_flip(&[0.3; 10], true), 1.0 / 1024.0);
    assert_eq!(sign_flip(&[0.3; 10], false), 1.0);
    let mut three = vec![0.0; 10];
    three[..3].copy_from_slice(&[0.56, 0.05, 0.01]);
    assert_eq!(sign_flip(&three, true), 1.0 / 8.0);
    assert_eq!(sign_flip(&[0.01; 30], true), 2f64.powi(-30));
    let x: Vec<f64> = (0..18)
        .map(|i| ((i * 7919) % 23) as f64 / 10.0 - 1.1)
        .collect();
    for greater in [true, false] {
        let observed: f64 = x.iter().sum();
        let scale: f64 = x.iter().map(|v| v.abs()).sum();
        let plain = (0u64..1 << x.len())
            .filter(|&signs| {
                let s = signed(&x, signs);
                if greater {
                    s >= observed - TIE * scale
                } else {
                    s <= observed + TIE * scale
                }
            })
            .count() as f64
            / (1u64 << x.len()) as f64;
        assert_eq!(sign_flip(&x, greater), plain, "greater = {greater}");
    }
}
