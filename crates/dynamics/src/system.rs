/// Largest state dimension [`crate::Stepper`] handles (its work arrays live on the stack).
pub const MAX_STATE_DIM: usize = 8;
/// Largest control dimension [`crate::Stepper`] handles.
pub const MAX_CONTROL_DIM: usize = 4;

/// A control-affine system `x' = f(x) + g(x) u`.
///
/// Matrices are written row-major into caller-provided slices, so a step allocates nothing.
pub trait ControlAffine: Send + Sync {
    /// Dimension `n` of the state `x`.
    fn state_dim(&self) -> usize;
    /// Dimension `m` of the control `u`.
    fn control_dim(&self) -> usize;
    /// The drift `f(x)`, written into `f` (length `n`).
    fn drift(&self, x: &[f64], f: &mut [f64]);
    /// The input matrix `g(x)`, written row-major into `g` (length `n * m`).
    fn input_matrix(&self, x: &[f64], g: &mut [f64]);
    /// The Jacobian `d(f(x) + g(x) u)/dx`, written row-major into `jac` (length `n * n`).
    fn field_jacobian_x(&self, x: &[f64], u: &[f64], jac: &mut [f64]);

    /// The vector field `F(x, u) = f(x) + g(x) u`, written into `out` (length `n`).
    fn field(&self, x: &[f64], u: &[f64], out: &mut [f64]) {
        let (n, m) = (self.state_dim(), self.control_dim());
        let mut g = [0.0; MAX_STATE_DIM * MAX_CONTROL_DIM];
        self.drift(x, out);
        self.input_matrix(x, &mut g[..n * m]);
        for i in 0..n {
            out[i] += (0..m).map(|j| g[i * m + j] * u[j]).sum::<f64>();
        }
    }
}
