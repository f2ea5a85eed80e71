//! A sparse test problem of the solver: a discretised pendulum-like chain of any length.
//!
//! In: a number of stages and whether the cost weighs the controls only. Out: an
//! [`NlpProblem`] whose KKT matrix is a band (the shape of a trajectory problem without the
//! shared gain), for the solver's tests and the `chain_figures` example.

use robust_core::nlp::{EvalError, NlpProblem};

/// A discretised pendulum-like chain: states (x_k, v_k), control u_k in [-1, 1],
/// `x_{k+1} = x_k + h v_k`, `v_{k+1} = v_k + h (u_k - sin x_k)`, cost `sum x^2 + v^2 + u^2`.
pub struct Chain {
    /// Stages.
    pub stages: usize,
    /// Cost on the controls only (the states' Hessian diagonal is then structurally zero
    /// apart from the dynamics' curvature).
    pub controls_only: bool,
}

impl Chain {
    const H: f64 = 0.01;
    fn weight(&self, i: usize) -> f64 {
        let last = 3 * self.stages;
        if !self.controls_only || i % 3 == 2 || i >= last {
            1.0
        } else {
            0.0
        }
    }
    fn idx(k: usize) -> (usize, usize, usize) {
        (3 * k, 3 * k + 1, 3 * k + 2)
    }
}

impl NlpProblem for Chain {
    fn num_variables(&self) -> usize {
        3 * (self.stages + 1)
    }
    fn num_constraints(&self) -> usize {
        2 * self.stages
    }
    fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.iter_mut().for_each(|v| *v = -f64::INFINITY);
        upper.iter_mut().for_each(|v| *v = f64::INFINITY);
        for k in 0..=self.stages {
            let (_, _, u) = Self::idx(k);
            lower[u] = -1.0;
            upper[u] = 1.0;
        }
        // The initial state is fixed.
        lower[0] = 1.0;
        upper[0] = 1.0;
        lower[1] = 0.0;
        upper[1] = 0.0;
    }
    fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.iter_mut().for_each(|v| *v = 0.0);
        upper.iter_mut().for_each(|v| *v = 0.0);
    }
    fn initial_point(&self, x: &mut [f64]) {
        x.iter_mut().for_each(|v| *v = 0.0);
        x[0] = 1.0;
    }
    fn jacobian_structure(&self) -> Vec<(usize, usize)> {
        let mut s = Vec::new();
        for k in 0..self.stages {
            let (x, v, u) = Self::idx(k);
            let (x1, v1, _) = Self::idx(k + 1);
            s.extend([(2 * k, x1), (2 * k, x), (2 * k, v)]);
            s.extend([
                (2 * k + 1, v1),
                (2 * k + 1, v),
                (2 * k + 1, u),
                (2 * k + 1, x),
            ]);
        }
        s
    }
    fn hessian_structure(&self) -> Vec<(usize, usize)> {
        (0..self.num_variables()).map(|i| (i, i)).collect()
    }
    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
        Ok((0..x.len()).map(|i| self.weight(i) * x[i] * x[i]).sum())
    }
    fn gradient(&mut self, x: &[f64], g: &mut [f64]) -> Result<(), EvalError> {
        for i in 0..x.len() {
            g[i] = 2.0 * self.weight(i) * x[i];
        }
        Ok(())
    }
    fn constraints(&mut self, z: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
        for k in 0..self.stages {
            let (x, v, u) = Self::idx(k);
            let (x1, v1, _) = Self::idx(k + 1);
            c[2 * k] = z[x1] - z[x] - Self::H * z[v];
            c[2 * k + 1] = z[v1] - z[v] - Self::H * (z[u] - z[x].sin());
        }
        Ok(())
    }
    fn jacobian_values(&mut self, z: &[f64], j: &mut [f64]) -> Result<(), EvalError> {
        for k in 0..self.stages {
            let (x, _, _) = Self::idx(k);
            j[7 * k..7 * k + 7].copy_from_slice(&[
                1.0,
                -1.0,
                -Self::H,
                1.0,
                -1.0,
                -Self::H,
                Self::H * z[x].cos(),
            ]);
        }
        Ok(())
    }
    fn hessian_values(
        &mut self,
        z: &[f64],
        s: f64,
        l: &[f64],
        h: &mut [f64],
    ) -> Result<(), EvalError> {
        for i in 0..h.len() {
            h[i] = 2.0 * s * self.weight(i);
        }
        for k in 0..self.stages {
            let (x, _, _) = Self::idx(k);
            h[x] += -Self::H * z[x].sin() * l[2 * k + 1];
        }
        Ok(())
    }
}
