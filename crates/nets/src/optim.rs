use faer::Mat;
use serde::{Deserialize, Serialize};

use crate::tensor::Tensor;

/// Adam (Kingma and Ba), bias-corrected, with optional clipping of the global gradient norm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator offset.
    pub eps: f64,
    /// Largest global gradient norm; larger gradients are scaled down to it.
    pub clip_norm: Option<f64>,
    /// Whether the moments and the step are computed in `f32` ([`Adam::with_f32_state`]).
    #[serde(default)]
    pub f32_state: bool,
    t: u64,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl Adam {
    /// Adam with the usual betas (0.9, 0.999) and `eps = 1e-8`.
    pub fn new(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            clip_norm: None,
            f32_state: false,
            t: 0,
            m: Vec::new(),
            v: Vec::new(),
        }
    }

    /// With global-norm gradient clipping.
    pub fn with_clip_norm(mut self, clip: f64) -> Self {
        self.clip_norm = Some(clip);
        self
    }

    /// With the moments and the step in `f32`, for networks whose values and gradients are
    /// `f32`: each moment is kept as an `f32` value (stored widened, so a checkpoint holds it
    /// exactly), and the update `lr m_hat / (sqrt(v_hat) + eps)` is computed in `f32` and
    /// subtracted from the `f64` parameter. Twice the vector lanes for the square root and the
    /// divisions, which are most of a step's time.
    pub fn with_f32_state(mut self) -> Self {
        self.f32_state = true;
        self
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// The first and second moments, one tensor per parameter (empty before the first step).
    pub fn moments(&self) -> (&[Tensor], &[Tensor]) {
        (&self.m, &self.v)
    }

    /// This optimiser with `steps` taken and the moments `m`, `v` (as [`Adam::moments`] gave
    /// them, for a resume), checked against the parameters' shapes `shapes` (rows, columns):
    /// both empty with no step taken, or one finite tensor per parameter of its shape. The
    /// error names the first tensor that does not fit.
    pub fn with_moments(
        mut self,
        steps: u64,
        (m, v): (Vec<Tensor>, Vec<Tensor>),
        shapes: &[(usize, usize)],
    ) -> Result<Self, String> {
        if m.is_empty() && v.is_empty() {
            if steps > 0 {
                return Err(format!("{steps} steps taken but no moments"));
            }
        } else {
            for (name, moments) in [("m", &m), ("v", &v)] {
                if moments.len() != shapes.len() {
                    return Err(format!(
                        "{} {name} tensors for {} parameters",
                        moments.len(),
                        shapes.len()
                    ));
                }
                for (k, (t, &(rows, cols))) in moments.iter().zip(shapes).enumerate() {
                    if (t.rows, t.cols) != (rows, cols) || t.data.len() != rows * cols {
                        return Err(format!(
                            "{name}[{k}] is {}x{} with {} entries, the parameter is {rows}x{cols}",
                            t.rows,
                            t.cols,
                            t.data.len()
                        ));
                    }
                    if let Some(e) = t.data.iter().position(|x| !x.is_finite()) {
                        return Err(format!("{name}[{k}] holds a non-finite value at entry {e}"));
                    }
                }
            }
            if let Some(e) = v.iter().flat_map(|t| &t.data).position(|x| *x < 0.0) {
                return Err(format!("a second moment is negative (entry {e} of v)"));
            }
        }
        self.t = steps;
        self.m = m;
        self.v = v;
        Ok(self)
    }

    /// One descent step `params -= lr * m_hat / (sqrt(v_hat) + eps)` for `grads = dL/dparams`.
    ///
    /// # Panics
    /// When `grads` does not match `params` in count or shapes (a programming error).
    #[track_caller]
    pub fn step(&mut self, params: &mut [Mat<f64>], grads: &[Mat<f64>]) {
        let mut refs: Vec<&mut Mat<f64>> = params.iter_mut().collect();
        self.step_refs(&mut refs, grads);
    }

    /// [`Adam::step`] on parameters that need not be contiguous (several networks' tensors).
    #[track_caller]
    pub(crate) fn step_refs(&mut self, params: &mut [&mut Mat<f64>], grads: &[Mat<f64>]) {
        assert_eq!(
            params.len(),
            grads.len(),
            "Adam::step: {} params, {} grads",
            params.len(),
            grads.len()
        );
        if self.m.is_empty() {
            self.m = params
                .iter()
                .map(|p| Tensor::from_mat(&Mat::zeros(p.nrows(), p.ncols())))
                .collect();
            self.v = self.m.clone();
        }
        let norm = grads
            .iter()
            .map(|g| g.squared_norm_l2())
            .sum::<f64>()
            .sqrt();
        let scale = match self.clip_norm {
            Some(c) if norm > c => c / norm,
            _ => 1.0,
        };
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let c1 = 1.0 - b1.powi(self.t as i32);
        let c2 = 1.0 - b2.powi(self.t as i32);
        let (lr, eps) = (self.lr, self.eps);
        // The loops compiled for the widest vector unit this CPU has (pulp's run-time
        // dispatch): the operations are IEEE's, so the bits are those of the plain loop.
        pulp::Arch::new().dispatch(AdamLoops {
            params,
            grads,
            moments: (&mut self.m, &mut self.v),
            f32_state: self.f32_state,
            scale,
            decays: (b1, b2),
            corrections: (c1, c2),
            lr,
            eps,
        });
    }
}

/// One Adam step's loops over every tensor, as a [`pulp::WithSimd`] operation: `with_simd` is
/// compiled once per instruction set and inlined into the target-feature function pulp picks.
struct AdamLoops<'a, 'p> {
    params: &'a mut [&'p mut Mat<f64>],
    grads: &'a [Mat<f64>],
    moments: (&'a mut Vec<Tensor>, &'a mut Vec<Tensor>),
    f32_state: bool,
    scale: f64,
    decays: (f64, f64),
    corrections: (f64, f64),
    lr: f64,
    eps: f64,
}

impl pulp::WithSimd for AdamLoops<'_, '_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self {
            params,
            grads,
            moments: (m, v),
            f32_state,
            scale,
            decays: (b1, b2),
            corrections: (c1, c2),
            lr,
            eps,
        } = self;
        for (k, (p, g)) in params.iter_mut().zip(grads).enumerate() {
            assert!(
                p.nrows() == g.nrows() && p.ncols() == g.ncols(),
                "Adam::step: param {k} is {}x{} but grad is {}x{}",
                p.nrows(),
                p.ncols(),
                g.nrows(),
                g.ncols()
            );
            let (m, v) = (&mut m[k].data, &mut v[k].data);
            let r = p.nrows();
            for j in 0..p.ncols() {
                let (pc, gc) = (p.col_as_slice_mut(j), g.col_as_slice(j));
                let (mc, vc) = (&mut m[j * r..(j + 1) * r], &mut v[j * r..(j + 1) * r]);
                let constants = (scale, (b1, b2), (c1, c2), lr, eps);
                if f32_state {
                    Constants::<f32>::of(constants).column(pc, gc, mc, vc);
                } else {
                    Constants::<f64>::of(constants).column(pc, gc, mc, vc);
                }
            }
        }
    }
}

/// The precision of Adam's arithmetic (its moments are stored as `f64` either way, holding
/// values of this precision).
trait Arith:
    Copy
    + PartialEq
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
{
    const ONE: Self;
    /// `v` rounded to this precision.
    fn of(v: f64) -> Self;
    /// The value as stored.
    fn wide(self) -> f64;
    fn sqrt(self) -> Self;
}

impl Arith for f64 {
    const ONE: Self = 1.0;
    fn of(v: f64) -> Self {
        v
    }
    fn wide(self) -> f64 {
        self
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

impl Arith for f32 {
    const ONE: Self = 1.0;
    fn of(v: f64) -> Self {
        v as f32
    }
    fn wide(self) -> f64 {
        f64::from(self)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
}

/// Adam's constants of one step in the precision of its arithmetic: the gradient's scale, the
/// decays, the bias corrections, the learning rate and `eps`.
#[derive(Clone, Copy)]
struct Constants<T> {
    scale: T,
    decays: (T, T),
    corrections: (T, T),
    lr: T,
    eps: T,
}

impl<T: Arith> Constants<T> {
    /// The constants `(scale, decays, corrections, lr, eps)`, each rounded to `T`.
    #[inline(always)]
    fn of((scale, (b1, b2), (c1, c2), lr, eps): (f64, (f64, f64), (f64, f64), f64, f64)) -> Self {
        Self {
            scale: T::of(scale),
            decays: (T::of(b1), T::of(b2)),
            corrections: (T::of(c1), T::of(c2)),
            lr: T::of(lr),
            eps: T::of(eps),
        }
    }

    /// One column's step. Once a bias correction has reached exactly 1 (in `f64` after about
    /// 350 steps for beta1 = 0.9 and 36,000 for beta2 = 0.999, sooner in `f32`), dividing by
    /// it is the identity: the loops without it give the same bits for a fraction of the
    /// divisions.
    #[inline(always)]
    fn column(self, p: &mut [f64], g: &[f64], m: &mut [f64], v: &mut [f64]) {
        let Self {
            corrections: (c1, c2),
            lr,
            eps,
            ..
        } = self;
        match (c1 == T::ONE, c2 == T::ONE) {
            (true, true) => adam_column(p, g, m, v, self, |m: T, v: T| lr * m / (v.sqrt() + eps)),
            (true, false) => adam_column(p, g, m, v, self, |m: T, v: T| {
                lr * m / ((v / c2).sqrt() + eps)
            }),
            _ => adam_column(p, g, m, v, self, |m: T, v: T| {
                lr * (m / c1) / ((v / c2).sqrt() + eps)
            }),
        }
    }
}

/// Adam's moment updates on one column in `T` (the gradient times `scale`, the decays), then
/// `p -= step(m, v)`.
#[inline(always)]
fn adam_column<T: Arith>(
    p: &mut [f64],
    g: &[f64],
    m: &mut [f64],
    v: &mut [f64],
    Constants {
        scale,
        decays: (b1, b2),
        ..
    }: Constants<T>,
    step: impl Fn(T, T) -> T,
) {
    for (((p, g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
        let gi = scale * T::of(*g);
        let mi = b1 * T::of(*m) + (T::ONE - b1) * gi;
        let vi = b2 * T::of(*v) + (T::ONE - b2) * gi * gi;
        *m = mi.wide();
        *v = vi.wide();
        *p -= step(mi, vi).wide();
    }
}

/// The Polyak (soft) target update `t <- tau * s + (1 - tau) * t` of one tensor; `tau = 1`
/// copies exactly.
#[track_caller]
pub(crate) fn polyak_one(t: &mut Mat<f64>, s: &Mat<f64>, tau: f64) {
    assert!(
        t.nrows() == s.nrows() && t.ncols() == s.ncols(),
        "polyak: shapes differ"
    );
    if tau == 1.0 {
        t.copy_from(s);
    } else {
        let keep = 1.0 - tau;
        // As in Adam: pulp's run-time dispatch to the CPU's vector width, the same bits.
        pulp::Arch::new().dispatch(PolyakLoop { t, s, tau, keep });
    }
}

/// [`polyak_one`]'s loop as a [`pulp::WithSimd`] operation (see [`AdamLoops`]).
struct PolyakLoop<'a> {
    t: &'a mut Mat<f64>,
    s: &'a Mat<f64>,
    tau: f64,
    keep: f64,
}

impl pulp::WithSimd for PolyakLoop<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { t, s, tau, keep } = self;
        for j in 0..t.ncols() {
            for (t, s) in t.col_as_slice_mut(j).iter_mut().zip(s.col_as_slice(j)) {
                *t = tau * s + keep * *t;
            }
        }
    }
}
