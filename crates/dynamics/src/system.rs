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

    /// What the CBF terms of a state need at once: the drift `f(x)` (length `n`), the input
    /// matrix `g(x)` (row-major, `n * m`), the drift's Jacobian `J_f = J_F(x, 0)` (row-major,
    /// `n * n`) and, for each control `j`, the Jacobian of the column `g(x) e_j`,
    /// `J_F(x, e_j) - J_f` (`m` blocks of `n * n`, one after another). The default evaluates
    /// [`ControlAffine::drift`], [`ControlAffine::input_matrix`] and
    /// [`ControlAffine::field_jacobian_x`]; a system may share their work (the Dubins cars
    /// evaluate one `sincos`), with the same values.
    fn fields_with_jacobians(
        &self,
        x: &[f64],
        f: &mut [f64],
        g: &mut [f64],
        jf: &mut [f64],
        jg: &mut [f64],
    ) {
        let (n, m) = (self.state_dim(), self.control_dim());
        self.drift(x, f);
        self.input_matrix(x, g);
        unit_control_jacobians(n, m, |u, jac| self.field_jacobian_x(x, u, jac), jf, jg);
    }

    /// The vector field `F(x, u) = f(x) + g(x) u`, written into `out` (length `n`).
    fn field(&self, x: &[f64], u: &[f64], out: &mut [f64]) {
        let (n, m) = (self.state_dim(), self.control_dim());
        let mut g = [0.0; MAX_STATE_DIM * MAX_CONTROL_DIM];
        self.drift(x, out);
        self.input_matrix(x, &mut g[..n * m]);
        add_input(n, m, &g, u, out);
    }

    /// What one stage of a differentiated integration step needs at once: the field
    /// `F(x, u)` (length `n`, as [`ControlAffine::field`]), its Jacobian `J_F(x, u)` (row-major,
    /// `n * n`, as [`ControlAffine::field_jacobian_x`]) and the input matrix `g(x)` (row-major,
    /// `n * m`). The default evaluates the three; a system may share their work (the Dubins
    /// cars evaluate one `sincos`), with the same values.
    fn field_with_jacobians(
        &self,
        x: &[f64],
        u: &[f64],
        field: &mut [f64],
        jac: &mut [f64],
        g: &mut [f64],
    ) {
        self.field(x, u, field);
        self.field_jacobian_x(x, u, jac);
        self.input_matrix(x, g);
    }
}

/// `out += g u` for the row-major input matrix `g` (`n x m`): the control's part of the field.
pub(crate) fn add_input(n: usize, m: usize, g: &[f64], u: &[f64], out: &mut [f64]) {
    for i in 0..n {
        out[i] += (0..m).map(|j| g[i * m + j] * u[j]).sum::<f64>();
    }
}

/// `jf = J_F(x, 0)` and, for each control `j`, `J_F(x, e_j) - jf` into block `j` of `jg`, from
/// `jacobian(u, out)`, which writes `J_F(x, u)` (row-major, `n * n`).
pub(crate) fn unit_control_jacobians(
    n: usize,
    m: usize,
    mut jacobian: impl FnMut(&[f64], &mut [f64]),
    jf: &mut [f64],
    jg: &mut [f64],
) {
    let mut e = [0.0; MAX_CONTROL_DIM];
    jacobian(&e[..m], jf);
    for j in 0..m {
        e[..m].fill(0.0);
        e[j] = 1.0;
        let block = &mut jg[j * n * n..(j + 1) * n * n];
        jacobian(&e[..m], block);
        for (b, z) in block.iter_mut().zip(&jf[..n * n]) {
            *b -= *z;
        }
    }
}
