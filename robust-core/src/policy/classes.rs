//! The built-in policy classes and [`Builtin`], the one chosen by name at run time.
//!
//! In: a class's sizes (hidden units, features). Out: types implementing
//! [`PolicyClass`]: the paper's constant gain, time-varying gains, a one-hidden-layer `tanh`
//! network fed the nominal state and the deviation, and a gain scheduled on fixed features of
//! the nominal state.

use super::{PolicyClass, PolicyError};
use crate::model::Scalar;
use nalgebra::{DMatrix, SMatrix};
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// `K dx` with the gain's row-major entries taken from `p`.
fn linear<D: Scalar, const NX: usize, const NU: usize>(p: &[D], dx: &[D; NX]) -> [D; NU] {
    std::array::from_fn(|a| {
        let mut s = D::zero();
        for b in 0..NX {
            s += p[a * NX + b] * dx[b];
        }
        s
    })
}

fn row_major<const NX: usize, const NU: usize>(w: &SMatrix<f64, NU, NX>) -> Vec<f64> {
    (0..NU * NX).map(|q| w[(q / NX, q % NX)]).collect()
}

/// A gain linear in its parameters, `K(x) = sum_{j < count} phi_j(x) Theta_j`, with the
/// features `phi_j` of [`ScheduleFeatures`] and `Theta_j` row-major at `offset + j nu nx` of
/// `y = (x_k, theta_k, theta)`: the closed forms of its Jacobian and contracted Hessian, which
/// every linear class (constant, time-varying, scheduled) shares. Each feature depends on at
/// most one state, so the Hessian has entries only between that state and itself or `Theta_j`.
struct LinearGain {
    features: ScheduleFeatures,
    count: usize,
    offset: usize,
}

impl LinearGain {
    /// One gain `Theta_0` (the constant feature) at `offset` of `y`.
    fn constant(offset: usize) -> Self {
        LinearGain {
            features: ScheduleFeatures::Affine,
            count: 1,
            offset,
        }
    }

    /// `K` from `params` (the `Theta_j`, one after another), its Jacobian into `jac`.
    fn jacobian_into<const NX: usize, const NU: usize>(
        &self,
        params: &[f64],
        nominal: &[f64; NX],
        jac: &mut DMatrix<f64>,
    ) -> SMatrix<f64, NU, NX> {
        let nw = NU * NX;
        let mut k = SMatrix::<f64, NU, NX>::zeros();
        jac.fill(0.0);
        for j in 0..self.count {
            let (phi, slope) = self.features.derivatives(j, nominal);
            for q in 0..nw {
                let t = params[j * nw + q];
                k[(q / NX, q % NX)] += phi * t;
                jac[(q, self.offset + j * nw + q)] = phi;
                if let Some(s) = slope {
                    jac[(q, s.state)] += s.first * t;
                }
            }
        }
        k
    }

    /// `sum_q c_q hess_y K_q` into `hess`: `phi_j'' (c . Theta_j)` on the state's diagonal and
    /// `phi_j' c_q` between the state and `Theta_j`'s entry `q`.
    fn hessian_into<const NX: usize, const NU: usize>(
        &self,
        params: &[f64],
        nominal: &[f64; NX],
        c: &SMatrix<f64, NU, NX>,
        hess: &mut DMatrix<f64>,
    ) {
        let nw = NU * NX;
        hess.fill(0.0);
        for j in 0..self.count {
            let Some(s) = self.features.derivatives(j, nominal).1 else {
                continue;
            };
            let theta_j = &params[j * nw..(j + 1) * nw];
            let weighted: f64 = (0..nw).map(|q| c[(q / NX, q % NX)] * theta_j[q]).sum();
            hess[(s.state, s.state)] += s.second * weighted;
            for q in 0..nw {
                let (i, p) = (s.state, self.offset + j * nw + q);
                let v = s.first * c[(q / NX, q % NX)];
                hess[(i, p)] += v;
                hess[(p, i)] += v;
            }
        }
    }
}

/// The paper's policy: `pi = W dx` with one gain for the whole horizon, `theta = vec(W)`
/// (row-major). Its linearisation is its parameter vector, so the transcription solves it
/// directly, with `W` in the border of the KKT matrix.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ConstantGain;

impl<const NX: usize, const NU: usize> PolicyClass<NX, NU> for ConstantGain {
    fn name(&self) -> String {
        "constant".into()
    }

    fn shared_params(&self) -> usize {
        NU * NX
    }

    fn feedback<D: Scalar>(
        &self,
        theta: &[D],
        _theta_k: &[D],
        _nominal: &[D; NX],
        dx: &[D; NX],
    ) -> [D; NU] {
        linear(theta, dx)
    }

    fn initial_params(&self, w: &SMatrix<f64, NU, NX>) -> (Vec<f64>, Vec<f64>) {
        (row_major(w), Vec::new())
    }

    fn is_constant_gain(&self) -> bool {
        true
    }

    fn gain_jacobian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        jac: &mut DMatrix<f64>,
    ) -> SMatrix<f64, NU, NX> {
        LinearGain::constant(NX + theta_k.len()).jacobian_into(theta, nominal, jac)
    }

    fn gain_hessian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        c: &SMatrix<f64, NU, NX>,
        hess: &mut DMatrix<f64>,
    ) {
        LinearGain::constant(NX + theta_k.len()).hessian_into(theta, nominal, c, hess)
    }
}

/// One gain per stage: `pi = K_k dx`, `theta_k = vec(K_k)` (row-major), no shared parameters.
/// It contains the constant gain, so its optimum is never worse.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TimeVaryingGain;

impl<const NX: usize, const NU: usize> PolicyClass<NX, NU> for TimeVaryingGain {
    fn name(&self) -> String {
        "time-varying".into()
    }

    fn shared_params(&self) -> usize {
        0
    }

    fn stage_params(&self) -> usize {
        NU * NX
    }

    fn feedback<D: Scalar>(
        &self,
        _theta: &[D],
        theta_k: &[D],
        _nominal: &[D; NX],
        dx: &[D; NX],
    ) -> [D; NU] {
        linear(theta_k, dx)
    }

    fn initial_params(&self, w: &SMatrix<f64, NU, NX>) -> (Vec<f64>, Vec<f64>) {
        (Vec::new(), row_major(w))
    }

    fn gain_jacobian_into(
        &self,
        _theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        jac: &mut DMatrix<f64>,
    ) -> SMatrix<f64, NU, NX> {
        LinearGain::constant(NX).jacobian_into(theta_k, nominal, jac)
    }

    fn gain_hessian_into(
        &self,
        _theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        c: &SMatrix<f64, NU, NX>,
        hess: &mut DMatrix<f64>,
    ) {
        LinearGain::constant(NX).hessian_into(theta_k, nominal, c, hess)
    }
}

/// A one-hidden-layer `tanh` network of the nominal state and the deviation,
/// `pi = W2 (tanh(W1x x + W1d dx + b) - tanh(W1x x + b))`, zero at `dx = 0` by construction.
///
/// Its linearisation `K(x) = W2 diag(1 - tanh^2(W1x x + b)) W1d` is a gain that varies with the
/// nominal state through a learned schedule; beyond the linearisation it saturates smoothly.
/// Parameters, in order: `W1x` (hidden x nx, row-major), `W1d` (hidden x nx), `b` (hidden),
/// `W2` (nu x hidden).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mlp {
    hidden: usize,
}

impl Mlp {
    /// A network with `hidden` units (at least one).
    pub fn new(hidden: usize) -> Result<Self, PolicyError> {
        if hidden == 0 {
            return Err(PolicyError::InvalidClass(
                "the network needs at least one hidden unit".into(),
            ));
        }
        Ok(Mlp { hidden })
    }

    /// The number of hidden units.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// The bias of unit `h` at the start: spread over `[-0.5, 0.5]` so that the units differ.
    fn initial_bias(&self, h: usize) -> f64 {
        if self.hidden == 1 {
            0.0
        } else {
            h as f64 / (self.hidden - 1) as f64 - 0.5
        }
    }
}

/// The network's parameters split into `W1x`, `W1d`, `b`, `W2`, and where each entry sits in
/// `y = (x, theta_k, theta)`.
struct MlpParams<'a> {
    w1x: &'a [f64],
    w1d: &'a [f64],
    bias: &'a [f64],
    w2: &'a [f64],
    /// The index of `theta`'s first entry in `y`.
    offset: usize,
    hidden: usize,
    nx: usize,
}

impl<'a> MlpParams<'a> {
    fn new(theta: &'a [f64], hidden: usize, nx: usize, offset: usize) -> Self {
        let (w1x, rest) = theta.split_at(hidden * nx);
        let (w1d, rest) = rest.split_at(hidden * nx);
        let (bias, w2) = rest.split_at(hidden);
        Self {
            w1x,
            w1d,
            bias,
            w2,
            offset,
            hidden,
            nx,
        }
    }

    /// `y`'s index of `W1x[h, i]`.
    fn w1x_at(&self, h: usize, i: usize) -> usize {
        self.offset + h * self.nx + i
    }

    /// Of `W1d[h, i]`.
    fn w1d_at(&self, h: usize, i: usize) -> usize {
        self.offset + (self.hidden + h) * self.nx + i
    }

    /// Of `b[h]`.
    fn bias_at(&self, h: usize) -> usize {
        self.offset + 2 * self.hidden * self.nx + h
    }

    /// Of `W2[a, h]`.
    fn w2_at(&self, a: usize, h: usize) -> usize {
        self.offset + 2 * self.hidden * self.nx + self.hidden + a * self.hidden + h
    }

    /// The first three derivatives of `tanh` at unit `h`'s pre-activation at the nominal
    /// state, `s_h = W1x_h x + b_h`: `(1 - t^2, -2 t (1 - t^2), (6 t^2 - 2) (1 - t^2))` with
    /// `t = tanh(s_h)` (the slope `K` takes from the unit, and its derivatives in `s_h`).
    fn slopes<const NX: usize>(&self, h: usize, nominal: &[f64; NX]) -> [f64; 3] {
        let s = self.bias[h]
            + (0..NX)
                .map(|i| self.w1x[h * NX + i] * nominal[i])
                .sum::<f64>();
        let t = s.tanh();
        let d1 = 1.0 - t * t;
        [d1, -2.0 * t * d1, (6.0 * t * t - 2.0) * d1]
    }

    /// The gradient of unit `h`'s pre-activation `s_h = W1x_h x + b_h` in `y`, as
    /// `(index, value)` pairs (`x_i`: `W1x[h, i]`; `W1x[h, i]`: `x_i`; `b_h`: 1): an iterator,
    /// so that the closed forms allocate nothing per unit.
    fn pre_activation_gradient<'b, const NX: usize>(
        &'b self,
        h: usize,
        nominal: &'b [f64; NX],
    ) -> impl Iterator<Item = (usize, f64)> + Clone + 'b {
        (0..NX)
            .map(move |i| (i, self.w1x[h * NX + i]))
            .chain((0..NX).map(move |i| (self.w1x_at(h, i), nominal[i])))
            .chain(std::iter::once((self.bias_at(h), 1.0)))
    }
}

impl<const NX: usize, const NU: usize> PolicyClass<NX, NU> for Mlp {
    fn name(&self) -> String {
        format!("mlp:{}", self.hidden)
    }

    /// Closed forms: `K_ab = sum_h W2[a, h] t1_h W1d[h, b]`, with `t1_h = tanh'(s_h)`, is
    /// linear in `W2` and `W1d` and depends on `x`, `W1x` and `b` through `s_h` alone.
    fn gain_jacobian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        jac: &mut DMatrix<f64>,
    ) -> SMatrix<f64, NU, NX> {
        let net = MlpParams::new(theta, self.hidden, NX, NX + theta_k.len());
        let mut k = SMatrix::<f64, NU, NX>::zeros();
        jac.fill(0.0);
        for h in 0..self.hidden {
            let [t1, t2, _] = net.slopes(h, nominal);
            let ds = net.pre_activation_gradient(h, nominal);
            for a in 0..NU {
                let w2 = net.w2[a * self.hidden + h];
                for b in 0..NX {
                    let (q, w1d) = (a * NX + b, net.w1d[h * NX + b]);
                    for (j, v) in ds.clone() {
                        jac[(q, j)] += w2 * t2 * w1d * v;
                    }
                    jac[(q, net.w1d_at(h, b))] += w2 * t1;
                    jac[(q, net.w2_at(a, h))] += t1 * w1d;
                    k[(a, b)] += w2 * t1 * w1d;
                }
            }
        }
        k
    }

    /// Closed form: `phi = sum_ab c_ab K_ab = sum_h t1_h q_h`, with
    /// `q_h = sum_ab W2[a, h] c_ab W1d[h, b]` bilinear in `W2` and `W1d`, so
    /// `hess phi = sum_h (t3 q_h ds ds^T + t2 q_h hess s + t2 (ds dq^T + dq ds^T) + t1 hess q)`,
    /// `t1, t2, t3` the first three derivatives of `tanh` at `s_h`.
    fn gain_hessian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        c: &SMatrix<f64, NU, NX>,
        hess: &mut DMatrix<f64>,
    ) {
        let net = MlpParams::new(theta, self.hidden, NX, NX + theta_k.len());
        hess.fill(0.0);
        for h in 0..self.hidden {
            let [t1, t2, t3] = net.slopes(h, nominal);
            let ds = net.pre_activation_gradient(h, nominal);
            // dq: W2[a, h] -> r_a = (c W1d_h)_a, W1d[h, b] -> p_b = (W2_h^T c)_b.
            let r: [f64; NU] =
                std::array::from_fn(|a| (0..NX).map(|b| c[(a, b)] * net.w1d[h * NX + b]).sum());
            let p: [f64; NX] = std::array::from_fn(|b| {
                (0..NU)
                    .map(|a| net.w2[a * self.hidden + h] * c[(a, b)])
                    .sum()
            });
            let mut q = 0.0;
            for (a, ra) in r.iter().enumerate() {
                q += net.w2[a * self.hidden + h] * ra;
            }
            let dq = (0..NU)
                .map(|a| (net.w2_at(a, h), r[a]))
                .chain((0..NX).map(|b| (net.w1d_at(h, b), p[b])));
            for (i, u) in ds.clone() {
                for (j, v) in ds.clone() {
                    hess[(i, j)] += t3 * q * u * v;
                }
                for (j, v) in dq.clone() {
                    hess[(i, j)] += t2 * u * v;
                    hess[(j, i)] += t2 * u * v;
                }
            }
            // hess s: d2 s / dx_i dW1x[h, i] = 1; hess q: d2 q / dW2[a, h] dW1d[h, b] = c_ab.
            for i in 0..NX {
                let (x, w) = (i, net.w1x_at(h, i));
                hess[(x, w)] += t2 * q;
                hess[(w, x)] += t2 * q;
            }
            for a in 0..NU {
                for b in 0..NX {
                    let (w2, w1d) = (net.w2_at(a, h), net.w1d_at(h, b));
                    hess[(w2, w1d)] += t1 * c[(a, b)];
                    hess[(w1d, w2)] += t1 * c[(a, b)];
                }
            }
        }
    }

    fn shared_params(&self) -> usize {
        self.hidden * (2 * NX + 1 + NU)
    }

    fn feedback<D: Scalar>(
        &self,
        theta: &[D],
        _theta_k: &[D],
        nominal: &[D; NX],
        dx: &[D; NX],
    ) -> [D; NU] {
        let hn = self.hidden;
        let (w1x, rest) = theta.split_at(hn * NX);
        let (w1d, rest) = rest.split_at(hn * NX);
        let (bias, w2) = rest.split_at(hn);
        let mut out = [D::zero(); NU];
        for h in 0..hn {
            let mut s = bias[h];
            let mut t = D::zero();
            for i in 0..NX {
                s += w1x[h * NX + i] * nominal[i];
                t += w1d[h * NX + i] * dx[i];
            }
            let act = (s + t).tanh() - s.tanh();
            for (a, o) in out.iter_mut().enumerate() {
                *o += w2[a * hn + h] * act;
            }
        }
        out
    }

    fn initial_params(&self, w: &SMatrix<f64, NU, NX>) -> (Vec<f64>, Vec<f64>) {
        let hn = self.hidden;
        // No weight on the nominal state: K(x) = w at every nominal state, the constant gain
        // nested exactly. The schedule still has a gradient there: that of
        // `1 - tanh^2(W1x x + b)` in `W1x` is `-2 tanh(b) (1 - tanh^2 b) x`, nonzero where
        // `b != 0` (the biases are spread).
        let w1x = vec![0.0; hn * NX];
        let bias: Vec<f64> = (0..hn).map(|h| self.initial_bias(h)).collect();
        // Unit h drives control h % nu; W2 diag(1 - tanh^2 b) W1d = w.
        let mut w2 = vec![0.0; NU * hn];
        let mut w1d = vec![0.0; hn * NX];
        for h in 0..hn {
            let a = h % NU;
            w2[a * hn + h] = 1.0;
            let count = (0..hn).filter(|g| g % NU == a).count() as f64;
            let slope = 1.0 - bias[h].tanh().powi(2);
            for b in 0..NX {
                w1d[h * NX + b] = w[(a, b)] / (count * slope);
            }
        }
        let mut theta = w1x;
        theta.extend(w1d);
        theta.extend(bias);
        theta.extend(w2);
        (theta, Vec::new())
    }
}

/// The fixed features `phi_j(x)` of the nominal state a [`Scheduled`] gain combines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScheduleFeatures {
    /// `1, x_1, ..., x_nx`.
    Affine,
    /// `1, sin x_1, ..., sin x_nx, cos x_1, ..., cos x_nx` (angles).
    Trig,
}

impl ScheduleFeatures {
    fn count(self, nx: usize) -> usize {
        match self {
            ScheduleFeatures::Affine => 1 + nx,
            ScheduleFeatures::Trig => 1 + 2 * nx,
        }
    }

    fn value<D: Scalar, const NX: usize>(self, j: usize, x: &[D; NX]) -> D {
        match (self, j) {
            (_, 0) => D::one(),
            (ScheduleFeatures::Affine, j) => x[j - 1],
            (ScheduleFeatures::Trig, j) if j <= NX => x[j - 1].sin(),
            (ScheduleFeatures::Trig, j) => x[j - 1 - NX].cos(),
        }
    }

    /// `phi_j(x)` and, unless it is the constant feature, its slope in the one state it
    /// depends on.
    fn derivatives<const NX: usize>(self, j: usize, x: &[f64; NX]) -> (f64, Option<Slope>) {
        let slope = |state: usize, first: f64, second: f64| {
            Some(Slope {
                state,
                first,
                second,
            })
        };
        match (self, j) {
            (_, 0) => (1.0, None),
            (ScheduleFeatures::Affine, j) => (x[j - 1], slope(j - 1, 1.0, 0.0)),
            (ScheduleFeatures::Trig, j) if j <= NX => {
                let (sin, cos) = x[j - 1].sin_cos();
                (sin, slope(j - 1, cos, -sin))
            }
            (ScheduleFeatures::Trig, j) => {
                let (sin, cos) = x[j - 1 - NX].sin_cos();
                (cos, slope(j - 1 - NX, -sin, -cos))
            }
        }
    }
}

/// The first and second derivative of a feature in the state `x_state` it depends on.
#[derive(Debug, Clone, Copy)]
struct Slope {
    state: usize,
    first: f64,
    second: f64,
}

/// A gain scheduled on the nominal state: `pi = K(x) dx`, `K(x) = sum_j phi_j(x) Theta_j`
/// with fixed features `phi_j` ([`ScheduleFeatures`]) and `theta = (vec Theta_0, vec Theta_1,
/// ...)` (each row-major).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Scheduled {
    /// The features.
    pub features: ScheduleFeatures,
}

impl<const NX: usize, const NU: usize> PolicyClass<NX, NU> for Scheduled {
    fn name(&self) -> String {
        match self.features {
            ScheduleFeatures::Affine => "scheduled".into(),
            ScheduleFeatures::Trig => "scheduled:trig".into(),
        }
    }

    fn shared_params(&self) -> usize {
        self.features.count(NX) * NU * NX
    }

    fn feedback<D: Scalar>(
        &self,
        theta: &[D],
        _theta_k: &[D],
        nominal: &[D; NX],
        dx: &[D; NX],
    ) -> [D; NU] {
        let nw = NU * NX;
        let mut out = [D::zero(); NU];
        for j in 0..self.features.count(NX) {
            let phi = self.features.value(j, nominal);
            let part: [D; NU] = linear(&theta[j * nw..(j + 1) * nw], dx);
            for a in 0..NU {
                out[a] += phi * part[a];
            }
        }
        out
    }

    fn initial_params(&self, w: &SMatrix<f64, NU, NX>) -> (Vec<f64>, Vec<f64>) {
        // Theta_0 = w and the rest zero: K(x) = w everywhere.
        let mut theta = row_major(w);
        theta.resize(self.features.count(NX) * NU * NX, 0.0);
        (theta, Vec::new())
    }

    fn gain_jacobian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        jac: &mut DMatrix<f64>,
    ) -> SMatrix<f64, NU, NX> {
        LinearGain {
            features: self.features,
            count: self.features.count(NX),
            offset: NX + theta_k.len(),
        }
        .jacobian_into(theta, nominal, jac)
    }

    fn gain_hessian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        c: &SMatrix<f64, NU, NX>,
        hess: &mut DMatrix<f64>,
    ) {
        LinearGain {
            features: self.features,
            count: self.features.count(NX),
            offset: NX + theta_k.len(),
        }
        .hessian_into(theta, nominal, c, hess)
    }
}

/// A built-in class chosen at run time, by name: `constant`, `time-varying`, `mlp:H`,
/// `scheduled` (affine features) or `scheduled:trig` (also its serde form, e.g. in a scenario).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Builtin {
    /// [`ConstantGain`].
    Constant,
    /// [`TimeVaryingGain`].
    TimeVarying,
    /// [`Mlp`].
    Mlp(Mlp),
    /// [`Scheduled`].
    Scheduled(Scheduled),
}

impl Builtin {
    /// The class's name, as [`FromStr`] reads it.
    pub fn name(&self) -> String {
        match self {
            Builtin::Constant => "constant".into(),
            Builtin::TimeVarying => "time-varying".into(),
            Builtin::Mlp(m) => format!("mlp:{}", m.hidden),
            Builtin::Scheduled(s) => match s.features {
                ScheduleFeatures::Affine => "scheduled".into(),
                ScheduleFeatures::Trig => "scheduled:trig".into(),
            },
        }
    }
}

impl TryFrom<String> for Builtin {
    type Error = PolicyError;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<Builtin> for String {
    fn from(b: Builtin) -> String {
        b.name()
    }
}

impl FromStr for Builtin {
    type Err = PolicyError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            PolicyError::InvalidClass(format!(
                "`{s}`: expected constant, time-varying, mlp:H (H hidden units), scheduled or \
                 scheduled:trig"
            ))
        };
        match s.trim() {
            "constant" => Ok(Builtin::Constant),
            "time-varying" => Ok(Builtin::TimeVarying),
            "scheduled" | "scheduled:affine" => Ok(Builtin::Scheduled(Scheduled {
                features: ScheduleFeatures::Affine,
            })),
            "scheduled:trig" => Ok(Builtin::Scheduled(Scheduled {
                features: ScheduleFeatures::Trig,
            })),
            other => match other.strip_prefix("mlp:") {
                Some(h) => Ok(Builtin::Mlp(Mlp::new(h.parse().map_err(|_| bad())?)?)),
                None => Err(bad()),
            },
        }
    }
}

impl<const NX: usize, const NU: usize> PolicyClass<NX, NU> for Builtin {
    fn name(&self) -> String {
        Builtin::name(self)
    }

    fn shared_params(&self) -> usize {
        match self {
            Builtin::Constant => PolicyClass::<NX, NU>::shared_params(&ConstantGain),
            Builtin::TimeVarying => PolicyClass::<NX, NU>::shared_params(&TimeVaryingGain),
            Builtin::Mlp(m) => PolicyClass::<NX, NU>::shared_params(m),
            Builtin::Scheduled(s) => PolicyClass::<NX, NU>::shared_params(s),
        }
    }

    fn stage_params(&self) -> usize {
        match self {
            Builtin::TimeVarying => PolicyClass::<NX, NU>::stage_params(&TimeVaryingGain),
            _ => 0,
        }
    }

    fn feedback<D: Scalar>(
        &self,
        theta: &[D],
        theta_k: &[D],
        nominal: &[D; NX],
        dx: &[D; NX],
    ) -> [D; NU] {
        match self {
            Builtin::Constant => ConstantGain.feedback(theta, theta_k, nominal, dx),
            Builtin::TimeVarying => TimeVaryingGain.feedback(theta, theta_k, nominal, dx),
            Builtin::Mlp(m) => m.feedback(theta, theta_k, nominal, dx),
            Builtin::Scheduled(s) => s.feedback(theta, theta_k, nominal, dx),
        }
    }

    fn initial_params(&self, w: &SMatrix<f64, NU, NX>) -> (Vec<f64>, Vec<f64>) {
        match self {
            Builtin::Constant => ConstantGain.initial_params(w),
            Builtin::TimeVarying => TimeVaryingGain.initial_params(w),
            Builtin::Mlp(m) => m.initial_params(w),
            Builtin::Scheduled(s) => s.initial_params(w),
        }
    }

    fn is_constant_gain(&self) -> bool {
        matches!(self, Builtin::Constant)
    }

    fn gain_jacobian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        jac: &mut DMatrix<f64>,
    ) -> SMatrix<f64, NU, NX> {
        match self {
            Builtin::Constant => ConstantGain.gain_jacobian_into(theta, theta_k, nominal, jac),
            Builtin::TimeVarying => {
                TimeVaryingGain.gain_jacobian_into(theta, theta_k, nominal, jac)
            }
            Builtin::Mlp(m) => m.gain_jacobian_into(theta, theta_k, nominal, jac),
            Builtin::Scheduled(s) => s.gain_jacobian_into(theta, theta_k, nominal, jac),
        }
    }

    fn gain_hessian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        c: &SMatrix<f64, NU, NX>,
        hess: &mut DMatrix<f64>,
    ) {
        match self {
            Builtin::Constant => ConstantGain.gain_hessian_into(theta, theta_k, nominal, c, hess),
            Builtin::TimeVarying => {
                TimeVaryingGain.gain_hessian_into(theta, theta_k, nominal, c, hess)
            }
            Builtin::Mlp(m) => m.gain_hessian_into(theta, theta_k, nominal, c, hess),
            Builtin::Scheduled(s) => s.gain_hessian_into(theta, theta_k, nominal, c, hess),
        }
    }
}
