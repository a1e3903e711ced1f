//! The elementwise operations where a finite difference cannot check them: far out in the tails
//! (where a naive formula overflows) and at their kinks (where the tape's derivative is a
//! convention: 0, the subgradient that keeps a clamped or rectified input from moving).

use amcbf_tape::{Mat, Tape, Var};

/// Values and gradients of `op` (summed) at the points `xs`.
fn at(xs: &[f64], op: impl Fn(&mut Tape, Var) -> Var) -> (Vec<f64>, Vec<f64>) {
    let mut t = Tape::new();
    let x = t.leaf(Mat::from_fn(1, xs.len(), |_, j| xs[j]));
    let y = op(&mut t, x);
    let values = (0..xs.len()).map(|j| t.value(y)[(0, j)]).collect();
    let s = t.sum(y);
    let g = t.backward(s).wrt(x);
    (values, (0..xs.len()).map(|j| g[(0, j)]).collect())
}

#[test]
fn sigmoid_and_softplus_stay_finite_and_right_in_the_tails() {
    let xs = [-800.0, -40.0, -1.5, 0.0, 2.0, 40.0, 800.0];
    let (s, ds) = at(&xs, |t, x| t.sigmoid(x));
    let (p, dp) = at(&xs, |t, x| t.softplus(x));
    for (j, &x) in xs.iter().enumerate() {
        // Reference values: for |x| <= 40 straight from the definitions, beyond from their
        // limits (sigmoid 0 or 1 to within e^-40, softplus 0 or x).
        let (sig, soft) = if x.abs() <= 40.0 {
            (1.0 / (1.0 + (-x).exp()), (1.0 + x.exp()).ln())
        } else if x > 0.0 {
            (1.0, x)
        } else {
            (0.0, 0.0)
        };
        assert!(
            s[j].is_finite() && (s[j] - sig).abs() <= 1e-15,
            "sigmoid({x}) = {}",
            s[j]
        );
        assert!(
            ds[j].is_finite() && (ds[j] - sig * (1.0 - sig)).abs() <= 1e-15,
            "sigmoid'({x}) = {}",
            ds[j]
        );
        assert!(
            p[j].is_finite() && (p[j] - soft).abs() <= 1e-12 * (1.0 + soft.abs()),
            "softplus({x}) = {} (want {soft})",
            p[j]
        );
        assert!(
            dp[j].is_finite() && (dp[j] - sig).abs() <= 1e-15,
            "softplus'({x}) = {}",
            dp[j]
        );
    }
}

#[test]
fn at_a_kink_the_derivative_is_zero() {
    let (_, relu) = at(&[0.0, 1.0, -1.0], |t, x| t.relu(x));
    assert_eq!(relu, [0.0, 1.0, 0.0]);
    let (_, abs) = at(&[0.0, 2.0, -2.0], |t, x| t.abs(x));
    assert_eq!(abs, [0.0, 1.0, -1.0]);
    // On the bounds of a clamp, and inside it.
    let (v, clamp) = at(&[-1.0, 1.0, 0.5, -3.0, 3.0], |t, x| t.clamp(x, -1.0, 1.0));
    assert_eq!(v, [-1.0, 1.0, 0.5, -1.0, 1.0]);
    assert_eq!(clamp, [0.0, 0.0, 1.0, 0.0, 0.0]);
}

/// Every elementwise operation's values against the formula it names (a gradient check compares
/// the tape with itself, so a wrong value with its matching derivative would pass it).
#[test]
fn elementwise_values_are_their_formulas() {
    let xs = [-1.7, -0.3, 0.4, 2.5];
    type Op = fn(&mut Tape, Var) -> Var;
    type Case = (&'static str, Op, fn(f64) -> f64);
    let cases: [Case; 13] = [
        ("scale", |t, x| t.scale(x, -2.5), |x| -2.5 * x),
        ("offset", |t, x| t.offset(x, 0.75), |x| x + 0.75),
        ("neg", |t, x| t.neg(x), |x| -x),
        ("relu", |t, x| t.relu(x), |x| x.max(0.0)),
        ("tanh", |t, x| t.tanh(x), f64::tanh),
        ("abs", |t, x| t.abs(x), f64::abs),
        ("exp", |t, x| t.exp(x), f64::exp),
        ("square", |t, x| t.square(x), |x| x * x),
        ("sin", |t, x| t.sin(x), f64::sin),
        ("cos", |t, x| t.cos(x), f64::cos),
        ("recip", |t, x| t.recip(x), |x| 1.0 / x),
        (
            "clamp",
            |t, x| t.clamp(x, -1.0, 1.0),
            |x| x.clamp(-1.0, 1.0),
        ),
        ("softplus", |t, x| t.softplus(x), |x| (1.0 + x.exp()).ln()),
    ];
    for (name, op, f) in cases {
        let (v, _) = at(&xs, op);
        for (j, &x) in xs.iter().enumerate() {
            assert!(
                (v[j] - f(x)).abs() <= 1e-14 * (1.0 + f(x).abs()),
                "{name}({x}) = {} (want {})",
                v[j],
                f(x)
            );
        }
    }
    let pos = [0.3, 1.0, 4.0];
    let (sq, _) = at(&pos, |t, x| t.sqrt(x));
    let (ln, _) = at(&pos, |t, x| t.ln(x));
    for (j, &x) in pos.iter().enumerate() {
        assert_eq!(sq[j], x.sqrt());
        assert_eq!(ln[j], x.ln());
    }
}
