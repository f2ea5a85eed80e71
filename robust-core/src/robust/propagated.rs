//! The `propagated` robust form and the input margins, stage by stage.
//!
//! In: one stage's Jacobians and second derivatives of `F` at `(x_k, u_k)`, the gain `W`, the
//! ellipsoid matrix `E_k` (a decision variable for `k >= 1`, `E_0 = S^-1` fixed) and the noise
//! covariance `Sigma_w`. Out: the propagation residual `E_{k+1} - M_k E_k M_k^T - Sigma_w`
//! (`M_k = A_k + B_k W`) on the upper triangle, its Jacobian blocks in `E_k`, `(x_k, u_k)` and
//! `W`, and its Lagrangian Hessian blocks; likewise for the input-margin rows
//! `u_max - u_a - kappa sqrt(w_a^T E_k w_a + delta^2) >= 0` (and the mirrored lower side).
//!
//! Symmetric matrices are packed as their upper triangle, row by row: `(0,0), (0,1), ...,
//! (0,n-1), (1,1), ...`. The Hessian leaves out the terms with third derivatives of `F`
//! (`d2 M / dz dz`) unless they are supplied ([`ThirdDerivatives`], the exact Hessian); every
//! other second derivative is always exact.

use crate::derivatives::{SecondDerivatives, ThirdDerivatives};
use nalgebra::{DMatrix, SMatrix};

/// Number of packed entries of a symmetric `n x n` matrix.
pub const fn packed_len(n: usize) -> usize {
    n * (n + 1) / 2
}

/// The `(i, j)` (with `i <= j`) of each packed index.
pub fn packed_pairs(n: usize) -> Vec<(usize, usize)> {
    let mut v = Vec::with_capacity(packed_len(n));
    for i in 0..n {
        for j in i..n {
            v.push((i, j));
        }
    }
    v
}

/// The packed indices of the diagonal entries `(i, i)`.
pub fn packed_diagonal(n: usize) -> impl Iterator<Item = usize> {
    // Row i starts after the rows 0..i, of n, n-1, ..., n-i+1 entries.
    (0..n).map(move |i| i * n - i * (i.saturating_sub(1)) / 2)
}

/// The symmetric matrix of a packed upper triangle.
pub fn unpack<const NX: usize>(packed: &[f64]) -> SMatrix<f64, NX, NX> {
    let mut m = SMatrix::zeros();
    for (p, (i, j)) in packed_pairs(NX).into_iter().enumerate() {
        m[(i, j)] = packed[p];
        m[(j, i)] = packed[p];
    }
    m
}

/// The packed upper triangle of a matrix.
pub fn pack<const NX: usize>(m: &SMatrix<f64, NX, NX>, out: &mut [f64]) {
    for (p, (i, j)) in packed_pairs(NX).into_iter().enumerate() {
        out[p] = m[(i, j)];
    }
}

/// The derivative of the unpacked matrix in packed entry `p`: `e_i e_j^T + e_j e_i^T`, or
/// `e_i e_i^T` on the diagonal.
fn basis<const NX: usize>(i: usize, j: usize) -> SMatrix<f64, NX, NX> {
    let mut m = SMatrix::zeros();
    m[(i, j)] = 1.0;
    m[(j, i)] = 1.0;
    m
}

/// `d tr(P E) / d E_p` for each packed entry `p` (`P` symmetric).
pub fn trace_gradient<const NX: usize>(p: &SMatrix<f64, NX, NX>) -> Vec<f64> {
    packed_pairs(NX)
        .into_iter()
        .map(|(i, j)| if i == j { p[(i, i)] } else { 2.0 * p[(i, j)] })
        .collect()
}

/// `dM/dz_i` for `z = (x, u)`: `dA/dz_i + dB/dz_i W`.
fn dm_dz<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    w: &SMatrix<f64, NU, NX>,
) -> Vec<SMatrix<f64, NX, NX>> {
    (0..NX)
        .map(|j| sd.da_dx(j) + sd.db_dx(j) * w)
        .chain((0..NU).map(|j| sd.da_du(j) + sd.db_du(j) * w))
        .collect()
}

/// `dB/dz_i` for `z = (x, u)`.
fn db_dz<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
) -> Vec<SMatrix<f64, NX, NU>> {
    (0..NX)
        .map(|j| sd.db_dx(j))
        .chain((0..NU).map(|j| sd.db_du(j)))
        .collect()
}

/// `dM/dW_q` for `q = a * NX + b` (row-major `W`): column `a` of `B` placed in column `b`.
fn dm_dw<const NX: usize, const NU: usize>(b: &SMatrix<f64, NX, NU>) -> Vec<SMatrix<f64, NX, NX>> {
    let mut v = Vec::with_capacity(NU * NX);
    for a in 0..NU {
        for c in 0..NX {
            let mut m = SMatrix::zeros();
            for i in 0..NX {
                m[(i, c)] = b[(i, a)];
            }
            v.push(m);
        }
    }
    v
}

/// The closed-loop matrix `M = A + B W`.
pub fn closed_loop<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    w: &SMatrix<f64, NU, NX>,
) -> SMatrix<f64, NX, NX> {
    sd.first.a + sd.first.b * w
}

/// `M E M^T + Sigma_w`: the next ellipsoid matrix.
pub fn propagate<const NX: usize>(
    m: &SMatrix<f64, NX, NX>,
    e: &SMatrix<f64, NX, NX>,
    sigma: &SMatrix<f64, NX, NX>,
) -> SMatrix<f64, NX, NX> {
    m * e * m.transpose() + sigma
}

/// The Jacobian of the packed residual `E_{k+1} - M E M^T - Sigma_w` of one stage, without the
/// identity in `E_{k+1}`: rows are packed entries, and the blocks are `(d/dE_k, d/dz, d/dW)`.
pub struct PropagationJacobian {
    /// `ne x ne`.
    pub de: DMatrix<f64>,
    /// `ne x (NX + NU)`.
    pub dz: DMatrix<f64>,
    /// `ne x (NU * NX)`.
    pub dw: DMatrix<f64>,
}

/// The Jacobian blocks of one stage's propagation residual at `E = e`.
pub fn propagation_jacobian<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    w: &SMatrix<f64, NU, NX>,
    e: &SMatrix<f64, NX, NX>,
) -> PropagationJacobian {
    let pairs = packed_pairs(NX);
    let ne = pairs.len();
    let m = closed_loop(sd, w);
    // d(M E M^T) in direction dM: dM E M^T + M E dM^T.
    let sym = |d: &SMatrix<f64, NX, NX>| {
        let t = d * e * m.transpose();
        t + t.transpose()
    };
    let column = |out: &mut DMatrix<f64>, col: usize, d: &SMatrix<f64, NX, NX>| {
        for (p, (i, j)) in pairs.iter().enumerate() {
            out[(p, col)] = -d[(*i, *j)];
        }
    };
    let mut de = DMatrix::zeros(ne, ne);
    for (q, (i, j)) in pairs.iter().enumerate() {
        column(&mut de, q, &(m * basis::<NX>(*i, *j) * m.transpose()));
    }
    let mut dz = DMatrix::zeros(ne, NX + NU);
    for (c, d) in dm_dz(sd, w).iter().enumerate() {
        column(&mut dz, c, &sym(d));
    }
    let mut dw = DMatrix::zeros(ne, NU * NX);
    for (c, d) in dm_dw(&sd.first.b).iter().enumerate() {
        column(&mut dw, c, &sym(d));
    }
    PropagationJacobian { de, dz, dw }
}

/// Lagrangian Hessian blocks of one stage (propagation or margin rows).
pub struct StageHessian {
    /// `(NX + NU) x (NX + NU)`, full.
    pub zz: DMatrix<f64>,
    /// `(NX + NU) x ne`: rows `z`, columns packed `E_k`.
    pub ze: DMatrix<f64>,
    /// `(NU * NX) x (NX + NU)`.
    pub wz: DMatrix<f64>,
    /// `(NU * NX) x ne`.
    pub we: DMatrix<f64>,
    /// `(NU * NX) x (NU * NX)`, full.
    pub ww: DMatrix<f64>,
    /// `ne x ne`, full.
    pub ee: DMatrix<f64>,
}

impl StageHessian {
    /// All blocks zero.
    pub fn zeros(nx: usize, nu: usize) -> Self {
        let (ns, ne, nw) = (nx + nu, packed_len(nx), nx * nu);
        StageHessian {
            zz: DMatrix::zeros(ns, ns),
            ze: DMatrix::zeros(ns, ne),
            wz: DMatrix::zeros(nw, ns),
            we: DMatrix::zeros(nw, ne),
            ww: DMatrix::zeros(nw, nw),
            ee: DMatrix::zeros(ne, ne),
        }
    }
}

/// `d3 F_r / dz_a dz_b dz_c` for `z = (x, u)`, from the stored orders.
fn third<const NX: usize, const NU: usize>(
    td: &ThirdDerivatives<NX, NU>,
    r: usize,
    idx: [usize; 3],
) -> f64 {
    // The x indices first, then the u ones, each in the given order.
    let (mut xs, mut us) = ([0; 3], [0; 3]);
    let (mut nx, mut nu) = (0, 0);
    for i in idx {
        if i < NX {
            xs[nx] = i;
            nx += 1;
        } else {
            us[nu] = i - NX;
            nu += 1;
        }
    }
    match (&xs[..nx], &us[..nu]) {
        ([j, k, l], []) => td.fxxx[r][*l][(*j, *k)],
        ([j, k], [l]) => td.fxxu[r][*l][(*j, *k)],
        ([j], [k, l]) => td.fxuu[r][*l][(*j, *k)],
        ([], [j, k, l]) => td.fuuu[r][*l][(*j, *k)],
        _ => 0.0,
    }
}

/// Adds the Hessian of `sum_p lambda_p c_p` for one stage's packed propagation residual
/// `c = E_{k+1} - M E M^T - Sigma_w`; the part with third derivatives of `F` only when `td` is
/// given.
pub fn add_propagation_hessian<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    td: Option<&ThirdDerivatives<NX, NU>>,
    w: &SMatrix<f64, NU, NX>,
    e: &SMatrix<f64, NX, NX>,
    lambda: &[f64],
    out: &mut StageHessian,
) {
    let pairs = packed_pairs(NX);
    // sum_p lambda_p C_p = tr(L C) with L symmetric, off-diagonal entries halved.
    let mut l = SMatrix::<f64, NX, NX>::zeros();
    for (p, (i, j)) in pairs.iter().enumerate() {
        let v = if i == j { lambda[p] } else { 0.5 * lambda[p] };
        l[(*i, *j)] = v;
        l[(*j, *i)] = v;
    }
    let m = closed_loop(sd, w);
    let dz = dm_dz(sd, w);
    let dbz = db_dz(sd);
    let dw = dm_dw(&sd.first.b);
    // G = tr(L M E M^T); the Lagrangian term is -G, and
    // d2G[d1, d2] = 2 tr(L d1 E d2^T) + 2 tr(L d12 E M^T).
    // tr(L d1 E d2^T) is the entrywise product of L d1 E with d2, and the derivative in E's
    // packed entry (i, j), 2 tr(L d E_ij M^T) = 2 tr(M^T L d E_ij), two entries of M^T L d:
    // two matrix products per direction instead of two per pair of directions.
    let mlt = m.transpose() * l;
    let left = |d: &SMatrix<f64, NX, NX>| (l * d * e, mlt * d);
    let (lz, mz): (Vec<_>, Vec<_>) = dz.iter().map(left).unzip();
    let (lw, mw): (Vec<_>, Vec<_>) = dw.iter().map(left).unzip();
    let bilinear = |a: &SMatrix<f64, NX, NX>, b: &SMatrix<f64, NX, NX>| -2.0 * a.dot(b);
    let packed = |q: &SMatrix<f64, NX, NX>, (i, j): (usize, usize)| {
        let t = if i == j {
            q[(i, i)]
        } else {
            q[(i, j)] + q[(j, i)]
        };
        -2.0 * t
    };
    // 2 tr(L M_ij E M^T) = 2 sum_r sum_m d3F_r/dz_m dz_i dz_j v_r[m], with
    // v_r = (Y[:, r], (W Y)[:, r]) and Y = E M^T L.
    let y = e * mlt;
    let wy = w * y;
    for i in 0..NX + NU {
        for j in 0..NX + NU {
            out.zz[(i, j)] += bilinear(&lz[i], &dz[j]);
            if let Some(td) = td {
                let mut t = 0.0;
                for r in 0..NX {
                    for c in 0..NX {
                        t += third(td, r, [c, i, j]) * y[(c, r)];
                    }
                    for a in 0..NU {
                        t += third(td, r, [NX + a, i, j]) * wy[(a, r)];
                    }
                }
                out.zz[(i, j)] -= 2.0 * t;
            }
        }
        for (q, &pair) in pairs.iter().enumerate() {
            out.ze[(i, q)] += packed(&mz[i], pair);
        }
    }
    for q in 0..dw.len() {
        let (a, c) = (q / NX, q % NX);
        for i in 0..NX + NU {
            // d2M / dz_i dW_{a c} is column a of dB/dz_i placed in column c:
            // tr(L d12 E M^T) = tr(Y d12) = sum_r Y[c, r] dB/dz_i[r, a].
            let t: f64 = (0..NX).map(|r| y[(c, r)] * dbz[i][(r, a)]).sum();
            out.wz[(q, i)] += bilinear(&lw[q], &dz[i]) - 2.0 * t;
        }
        for (p, &pair) in pairs.iter().enumerate() {
            out.we[(q, p)] += packed(&mw[q], pair);
        }
        for (s, dws) in dw.iter().enumerate() {
            out.ww[(q, s)] += bilinear(&lw[q], dws);
        }
    }
}

/// The smoothing `delta` of the margin's spread `sqrt(w_a^T E w_a + delta^2)`: it keeps the
/// rows differentiable at `W = 0` (the usual start) and moves them by at most `delta` (about
/// `delta^2 / (2 sqrt(q))` once the spread is well away from zero).
pub const MARGIN_SMOOTHING: f64 = 1e-8;

/// One input-margin row: control `a` and the side, `u_max - u_a - kappa s >= 0` (upper) or
/// `u_a - u_min - kappa s >= 0` (lower), with the spread `s = sqrt(w_a^T E w_a + delta^2)`
/// ([`MARGIN_SMOOTHING`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarginRow {
    /// The control.
    pub control: usize,
    /// The bound it tightens.
    pub bound: f64,
    /// Upper (true) or lower side.
    pub upper: bool,
}

/// The spread `sqrt(w^T E w + delta^2)` of control `a`.
pub fn spread<const NX: usize, const NU: usize>(
    a: usize,
    w: &SMatrix<f64, NU, NX>,
    e: &SMatrix<f64, NX, NX>,
) -> f64 {
    let wa = w.row(a).transpose();
    let q = (wa.transpose() * e * wa)[(0, 0)];
    (q + MARGIN_SMOOTHING * MARGIN_SMOOTHING).sqrt()
}

impl MarginRow {
    /// The row's value.
    pub fn value<const NX: usize, const NU: usize>(
        &self,
        kappa: f64,
        u: &[f64; NU],
        w: &SMatrix<f64, NU, NX>,
        e: &SMatrix<f64, NX, NX>,
    ) -> f64 {
        let room = if self.upper {
            self.bound - u[self.control]
        } else {
            u[self.control] - self.bound
        };
        room - kappa * spread(self.control, w, e)
    }

    /// The gradient of `q = w_a^T E w_a` in row `a` of `W` and in packed `E`.
    fn q_gradient<const NX: usize, const NU: usize>(
        &self,
        w: &SMatrix<f64, NU, NX>,
        e: &SMatrix<f64, NX, NX>,
    ) -> ([f64; NX], Vec<f64>) {
        let wa = w.row(self.control).transpose();
        let ew = e * wa;
        let dw = std::array::from_fn(|b| 2.0 * ew[b]);
        let de = packed_pairs(NX)
            .into_iter()
            .map(|(i, j)| {
                if i == j {
                    wa[i] * wa[i]
                } else {
                    2.0 * wa[i] * wa[j]
                }
            })
            .collect();
        (dw, de)
    }

    /// The gradient in `u_a`, in row `a` of `W` (`NX` entries) and in packed `E` (`ne`).
    pub fn gradient<const NX: usize, const NU: usize>(
        &self,
        kappa: f64,
        _u: &[f64; NU],
        w: &SMatrix<f64, NU, NX>,
        e: &SMatrix<f64, NX, NX>,
    ) -> (f64, [f64; NX], Vec<f64>) {
        let s = spread(self.control, w, e);
        let (qw, qe) = self.q_gradient(w, e);
        let c = -kappa / (2.0 * s);
        let du = if self.upper { -1.0 } else { 1.0 };
        (
            du,
            qw.map(|v| c * v),
            qe.into_iter().map(|v| c * v).collect(),
        )
    }

    /// Adds `mu` times the row's Hessian, `-kappa (d2q / (2 s) - dq dq^T / (4 s^3))`, to the
    /// `W`-`W`, `W`-`E` and `E`-`E` blocks (the row is linear in `u`).
    pub fn add_hessian<const NX: usize, const NU: usize>(
        &self,
        kappa: f64,
        mu: f64,
        w: &SMatrix<f64, NU, NX>,
        e: &SMatrix<f64, NX, NX>,
        out: &mut StageHessian,
    ) {
        let wa = w.row(self.control).transpose();
        let s = spread(self.control, w, e);
        let (qw, qe) = self.q_gradient(w, e);
        let c1 = -kappa * mu / (2.0 * s);
        let c2 = kappa * mu / (4.0 * s * s * s);
        let a = self.control;
        for b in 0..NX {
            for c in 0..NX {
                out.ww[(a * NX + b, a * NX + c)] += c1 * 2.0 * e[(b, c)] + c2 * qw[b] * qw[c];
            }
        }
        for (p, (i, j)) in packed_pairs(NX).into_iter().enumerate() {
            let d = basis::<NX>(i, j) * wa;
            for b in 0..NX {
                out.we[(a * NX + b, p)] += c1 * 2.0 * d[b] + c2 * qw[b] * qe[p];
            }
            for (r, qr) in qe.iter().enumerate() {
                out.ee[(p, r)] += c2 * qe[p] * qr;
            }
        }
    }
}

/// The margin rows of one stage for finite control bounds, upper side before lower, control by
/// control.
pub fn margin_rows<const NU: usize>(lower: &[f64; NU], upper: &[f64; NU]) -> Vec<MarginRow> {
    let mut v = Vec::new();
    for a in 0..NU {
        if upper[a].is_finite() {
            v.push(MarginRow {
                control: a,
                bound: upper[a],
                upper: true,
            });
        }
        if lower[a].is_finite() {
            v.push(MarginRow {
                control: a,
                bound: lower[a],
                upper: false,
            });
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_round_trip() {
        let m = SMatrix::<f64, 3, 3>::from_fn(|i, j| (i + j) as f64 + 0.5 * (i * j) as f64);
        let mut p = vec![0.0; packed_len(3)];
        pack(&m, &mut p);
        assert_eq!(p, vec![0.0, 1.0, 2.0, 2.5, 4.0, 6.0]);
        assert_eq!(unpack::<3>(&p), m);
    }
}
