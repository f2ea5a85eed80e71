//! A profile (envelope) `L D L^T` for banded matrices with a few dense rows, the shape of a
//! trajectory KKT matrix whose shared gain `W` touches every stage.
//!
//! In: a [`SymmetricPattern`] and an [`Ordering`], then values in the pattern's order.
//! Out: the inertia from the signs of `D` (no pivoting, exactly like
//! [`FaerLdlt`](crate::linsolve::FaerLdlt), so the solver's inertia correction is unchanged) and
//! solves with the factor, behind [`SymmetricFactorization`].
//!
//! The ordering [`Ordering::Amd`] is read here as "the band ordering": the rows of high degree
//! (the border) go last, the others in reverse Cuthill-McKee order. In that order the envelope
//! of each row (from its first nonzero to the diagonal) holds all of its fill, so the factor is
//! stored row by row in one contiguous array and each entry is a dot product of two contiguous
//! slices.
//!
//! The solver's band path is the blocked [`BandLdlt`](crate::band_ldlt::BandLdlt), which reuses
//! [`band_ordering`] and is faster per entry; this row-by-row version stays as a second
//! implementation to test against.

use crate::linsolve::{
    Grouping, Inertia, LinsolveError, Ordering, SymmetricFactorization, SymmetricPattern,
    group_by_key, non_finite,
};

/// A row is in the dense border when its degree exceeds this many times the average (and 16).
const DENSE_FACTOR: usize = 8;

/// Profile `L D L^T` without pivoting.
#[derive(Debug, Clone, Default)]
pub struct ProfileLdlt {
    n: usize,
    /// `perm[k]`: the original index eliminated `k`-th.
    perm: Vec<usize>,
    /// Number of dense rows ordered last (0 for a given ordering).
    border: usize,
    /// The pattern's column starts (to name the column of a bad value).
    col_ptr: Vec<usize>,
    /// First column of row `k`'s envelope (`first[k] <= k`).
    first: Vec<usize>,
    /// Start of row `k`'s off-diagonal entries in `l`, length `n + 1`.
    row_start: Vec<usize>,
    /// For each slot of the pattern, its place: `l` index, or `usize::MAX - k` for `d[k]`.
    place: Vec<usize>,
    l: Vec<f64>,
    d: Vec<f64>,
    /// `L_ik d_k` of the row being factored.
    scratch: Vec<f64>,
    /// The right-hand side in elimination order.
    work: Vec<f64>,
    factored: bool,
}

impl ProfileLdlt {
    /// An empty factorisation; call [`SymmetricFactorization::analyze`] first.
    pub fn new() -> Self {
        Self::default()
    }

    /// The elimination order computed by the last analysis: `perm[k]` is eliminated `k`-th.
    pub fn permutation(&self) -> &[usize] {
        &self.perm
    }

    /// Number of dense rows the band ordering put last.
    pub fn border(&self) -> usize {
        self.border
    }

    /// The largest distance from a row's first envelope entry to its diagonal, over the rows
    /// before the border.
    pub fn bandwidth(&self) -> usize {
        (0..self.n - self.border)
            .map(|k| k - self.first[k])
            .max()
            .unwrap_or(0)
    }
}

/// The symmetric adjacency (off-diagonal) of a pattern in compressed rows.
fn adjacency(p: &SymmetricPattern) -> (Vec<usize>, Vec<usize>) {
    let n = p.n;
    let mut count = vec![0usize; n + 1];
    for j in 0..n {
        for &i in &p.row_idx[p.col_ptr[j]..p.col_ptr[j + 1]] {
            if i != j {
                count[i + 1] += 1;
                count[j + 1] += 1;
            }
        }
    }
    for k in 0..n {
        count[k + 1] += count[k];
    }
    let mut next = count.clone();
    let mut adj = vec![0usize; count[n]];
    for j in 0..n {
        for &i in &p.row_idx[p.col_ptr[j]..p.col_ptr[j + 1]] {
            if i != j {
                adj[next[i]] = j;
                next[i] += 1;
                adj[next[j]] = i;
                next[j] += 1;
            }
        }
    }
    (count, adj)
}

/// The band ordering: reverse Cuthill-McKee on the rows of ordinary degree, then the dense rows.
/// Returns the permutation (`perm[k]` is eliminated `k`-th) and the number of dense rows.
pub fn band_ordering(pattern: &SymmetricPattern) -> (Vec<usize>, usize) {
    let n = pattern.n;
    let (ptr, adj) = adjacency(pattern);
    let degree = |v: usize| ptr[v + 1] - ptr[v];
    let average = adj.len().checked_div(n).unwrap_or(0);
    let threshold = (DENSE_FACTOR * average).max(16);
    let dense: Vec<bool> = (0..n).map(|v| degree(v) > threshold).collect();
    let mut visited = dense.clone();
    // Start each component from a node of least degree (the nodes by degree, then index;
    // past 2^32 rows, by index alone).
    let sparse = || (0..n).filter(|&v| !dense[v]);
    let starts = group_by_key(threshold + 1, |g: &mut Grouping<usize>| {
        for v in sparse() {
            g.push(degree(v), v);
        }
    })
    .map_or_else(|| sparse().collect(), |(_, by_degree)| by_degree);
    let mut order = Vec::with_capacity(n);
    let mut neighbours = Vec::new();
    for &s in &starts {
        if visited[s] {
            continue;
        }
        visited[s] = true;
        let mut head = order.len();
        order.push(s);
        while head < order.len() {
            let v = order[head];
            head += 1;
            neighbours.clear();
            neighbours.extend(
                adj[ptr[v]..ptr[v + 1]]
                    .iter()
                    .copied()
                    .filter(|&w| !visited[w]),
            );
            neighbours.sort_by_key(|&w| (degree(w), w));
            neighbours.dedup();
            for &w in &neighbours {
                visited[w] = true;
                order.push(w);
            }
        }
    }
    order.reverse();
    let border = n - order.len();
    order.extend((0..n).filter(|&v| dense[v]));
    (order, border)
}

pub(crate) fn check_permutation(perm: &[usize], n: usize) -> Result<(), LinsolveError> {
    if perm.len() != n {
        return Err(LinsolveError::InvalidOrdering(format!(
            "length {} for dimension {n}",
            perm.len()
        )));
    }
    let mut seen = vec![false; n];
    for &p in perm {
        if p >= n || seen[p] {
            return Err(LinsolveError::InvalidOrdering(format!(
                "index {p} out of range or repeated"
            )));
        }
        seen[p] = true;
    }
    Ok(())
}

impl SymmetricFactorization for ProfileLdlt {
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        ordering: &Ordering,
    ) -> Result<(), LinsolveError> {
        pattern.validate()?;
        let n = pattern.n;
        let (perm, border) = match ordering {
            Ordering::Amd => band_ordering(pattern),
            Ordering::Natural => ((0..n).collect(), 0),
            Ordering::Custom(p) => {
                check_permutation(p, n)?;
                (p.clone(), 0)
            }
        };
        let mut inverse = vec![0usize; n];
        for (k, &p) in perm.iter().enumerate() {
            inverse[p] = k;
        }
        let mut first: Vec<usize> = (0..n).collect();
        for j in 0..n {
            for &i in &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]] {
                let (a, b) = (inverse[i], inverse[j]);
                let (row, col) = (a.max(b), a.min(b));
                first[row] = first[row].min(col);
            }
        }
        let mut row_start = Vec::with_capacity(n + 1);
        row_start.push(0usize);
        for k in 0..n {
            row_start.push(row_start[k] + (k - first[k]));
        }
        let mut place = Vec::with_capacity(pattern.nnz());
        for j in 0..n {
            for &i in &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]] {
                let (a, b) = (inverse[i], inverse[j]);
                let (row, col) = (a.max(b), a.min(b));
                place.push(if row == col {
                    usize::MAX - row
                } else {
                    row_start[row] + (col - first[row])
                });
            }
        }
        self.n = n;
        self.l = vec![0.0; row_start[n]];
        self.d = vec![0.0; n];
        self.scratch = vec![0.0; n];
        self.work = vec![0.0; n];
        self.perm = perm;
        self.border = border;
        self.col_ptr = pattern.col_ptr.clone();
        self.first = first;
        self.row_start = row_start;
        self.place = place;
        self.factored = false;
        Ok(())
    }

    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError> {
        self.factored = false;
        if self.perm.len() != self.n || self.row_start.len() != self.n + 1 {
            return Err(LinsolveError::NotFactored);
        }
        if values.len() != self.place.len() {
            return Err(LinsolveError::WrongLength {
                expected: self.place.len(),
                got: values.len(),
            });
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(non_finite(values, &self.col_ptr));
        }
        self.l.fill(0.0);
        self.d.fill(0.0);
        for (&p, &v) in self.place.iter().zip(values) {
            if p >= self.l.len() {
                self.d[usize::MAX - p] += v;
            } else {
                self.l[p] += v;
            }
        }
        let mut inertia = Inertia::default();
        for i in 0..self.n {
            let fi = self.first[i];
            let ri = self.row_start[i];
            // Row i: t_j = a_ij - sum_k t_k L_jk, L_ij = t_j / d_j, d_i = a_ii - sum_j t_j L_ij.
            let mut di = self.d[i];
            for j in fi..i {
                let fj = self.first[j];
                let k0 = fi.max(fj);
                let rj = self.row_start[j];
                let t_row = &self.scratch[k0..j];
                let l_j = &self.l[rj + (k0 - fj)..rj + (j - fj)];
                let dot: f64 = t_row.iter().zip(l_j).map(|(a, b)| a * b).sum();
                let t = self.l[ri + (j - fi)] - dot;
                self.scratch[j] = t;
                let lij = t / self.d[j];
                self.l[ri + (j - fi)] = lij;
                di -= t * lij;
            }
            if di == 0.0 || !di.is_finite() {
                // The factorisation stops at a zero pivot, as the faer path does.
                return Ok(Inertia {
                    positive: 0,
                    negative: 0,
                    zero: 1,
                });
            }
            self.d[i] = di;
            if di > 0.0 {
                inertia.positive += 1;
            } else {
                inertia.negative += 1;
            }
        }
        self.factored = true;
        Ok(inertia)
    }

    fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinsolveError> {
        if !self.factored {
            return Err(LinsolveError::NotFactored);
        }
        if rhs.len() != self.n {
            return Err(LinsolveError::WrongLength {
                expected: self.n,
                got: rhs.len(),
            });
        }
        let y = &mut self.work;
        for (k, &p) in self.perm.iter().enumerate() {
            y[k] = rhs[p];
        }
        for i in 0..self.n {
            let fi = self.first[i];
            let row = &self.l[self.row_start[i]..self.row_start[i + 1]];
            let dot: f64 = row.iter().zip(&y[fi..i]).map(|(a, b)| a * b).sum();
            y[i] -= dot;
        }
        for (v, d) in y.iter_mut().zip(&self.d) {
            *v /= d;
        }
        for i in (0..self.n).rev() {
            let fi = self.first[i];
            let yi = y[i];
            let row = &self.l[self.row_start[i]..self.row_start[i + 1]];
            for (v, l) in y[fi..i].iter_mut().zip(row) {
                *v -= l * yi;
            }
        }
        for (k, &p) in self.perm.iter().enumerate() {
            rhs[p] = y[k];
        }
        Ok(())
    }

    fn factor_nnz(&self) -> usize {
        self.l.len() + self.n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linsolve::{FaerLdlt, pattern_from_entries};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random symmetric banded matrix (half-bandwidth `b`) with `border` dense rows mixed into
    /// random positions, as (row, col, value) of either triangle, and its dimension.
    fn banded_plus_border(
        rng: &mut ChaCha8Rng,
        n: usize,
        b: usize,
        border: usize,
        definite: bool,
    ) -> (usize, Vec<(usize, usize, f64)>) {
        let dim = n + border;
        // Scatter the band and border over the indices so the ordering has work to do.
        let mut at: Vec<usize> = (0..dim).collect();
        for i in (1..dim).rev() {
            let j = rng.random_range(0..=i);
            at.swap(i, j);
        }
        let mut e = Vec::new();
        for i in 0..n {
            let d: f64 = rng.random_range(0.5..2.0);
            let diag = if definite {
                d + 2.0 * b as f64 + border as f64
            } else if rng.random_bool(0.5) {
                d
            } else {
                -d
            };
            e.push((at[i], at[i], diag));
            for j in i.saturating_sub(b)..i {
                if rng.random_bool(0.7) {
                    e.push((at[i], at[j], rng.random_range(-1.0..1.0)));
                }
            }
        }
        for r in 0..border {
            let row = at[n + r];
            e.push((row, row, if definite { n as f64 } else { -1.0 }));
            for j in 0..n {
                if rng.random_bool(0.8) {
                    e.push((row, at[j], rng.random_range(-0.5..0.5)));
                }
            }
        }
        (dim, e)
    }

    fn dense_inertia(dim: usize, e: &[(usize, usize, f64)]) -> (usize, usize) {
        let mut m = nalgebra::DMatrix::<f64>::zeros(dim, dim);
        for &(i, j, v) in e {
            m[(i, j)] += v;
            if i != j {
                m[(j, i)] += v;
            }
        }
        let eig = m.symmetric_eigen();
        let pos = eig.eigenvalues.iter().filter(|&&v| v > 0.0).count();
        (pos, dim - pos)
    }

    fn setup(dim: usize, e: &[(usize, usize, f64)]) -> (SymmetricPattern, Vec<f64>) {
        let pairs: Vec<(usize, usize)> = e.iter().map(|&(i, j, _)| (i, j)).collect();
        let (pattern, slot) = pattern_from_entries(dim, &pairs).expect("valid entries");
        let mut values = vec![0.0; pattern.nnz()];
        for (&s, &(_, _, v)) in slot.iter().zip(e) {
            values[s] += v;
        }
        (pattern, values)
    }

    #[test]
    fn band_ordering_is_a_permutation_with_the_border_last() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (dim, e) = banded_plus_border(&mut rng, 300, 3, 2, true);
        let (pattern, _) = setup(dim, &e);
        let (perm, border) = band_ordering(&pattern);
        check_permutation(&perm, dim).expect("a permutation");
        assert_eq!(border, 2);
        let mut f = ProfileLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).expect("analysis");
        assert_eq!(f.permutation(), &perm[..]);
        assert_eq!(f.border(), 2);
        // The band is recovered: RCM on a scattered band of half-width 3.
        assert!(f.bandwidth() <= 12, "bandwidth {}", f.bandwidth());
        // The profile is linear in the size, not quadratic.
        assert!(f.factor_nnz() < 30 * dim, "nnz(L) {}", f.factor_nnz());
    }

    #[test]
    fn inertia_and_residual_match_the_dense_oracle_and_faer() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut compared = 0;
        for case in 0..24 {
            let n = rng.random_range(5..80);
            let b = rng.random_range(1..5);
            let border = rng.random_range(0..4);
            let definite = case % 3 == 0;
            let (dim, e) = banded_plus_border(&mut rng, n, b, border, definite);
            let (pattern, values) = setup(dim, &e);
            let mut f = ProfileLdlt::new();
            f.analyze(&pattern, &Ordering::Amd).expect("analysis");
            let inertia = f.factor(&values).expect("finite values");
            let mut faer = FaerLdlt::new();
            faer.analyze(&pattern, &Ordering::Amd).expect("analysis");
            let faer_inertia = faer.factor(&values).expect("finite values");
            if inertia.zero > 0 || faer_inertia.zero > 0 {
                continue;
            }
            let (pos, neg) = dense_inertia(dim, &e);
            assert_eq!(
                (inertia.positive, inertia.negative),
                (pos, neg),
                "case {case}"
            );
            assert_eq!(inertia, faer_inertia, "case {case}");
            let x: Vec<f64> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut rhs = vec![0.0; dim];
            pattern.sym_matvec(&values, &x, &mut rhs);
            let norm_b = rhs.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            f.solve_in_place(&mut rhs).expect("solve");
            let mut r = vec![0.0; dim];
            pattern.sym_matvec(&values, &rhs, &mut r);
            let mut back = vec![0.0; dim];
            pattern.sym_matvec(&values, &x, &mut back);
            let res = r
                .iter()
                .zip(&back)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                res <= 1e-9 * norm_b.max(1.0),
                "case {case}: residual {res:e}"
            );
            compared += 1;
        }
        assert!(compared >= 20, "only {compared} cases without a zero pivot");
    }

    /// A pendulum-shaped KKT matrix: per stage 2 states and 1 control with a dense 3x3 Hessian
    /// block coupled to the 2 gain entries `W`, 2 defect rows on the stage and the next state,
    /// `-1e-8` on the constraint diagonal. Variables first, then constraints, W last among the
    /// variables: the layout of the solver, not a band.
    fn trajectory_kkt(stages: usize) -> (usize, Vec<(usize, usize, f64)>) {
        let nv = 3 * stages + 2 + 2;
        let w0 = 3 * stages + 2;
        let dim = nv + 2 * stages;
        let mut e = Vec::new();
        for k in 0..stages {
            let z = 3 * k;
            for i in 0..3 {
                e.push((z + i, z + i, 4.0));
                for j in 0..i {
                    e.push((z + i, z + j, 0.3));
                }
                for q in 0..2 {
                    e.push((w0 + q, z + i, 0.1));
                }
            }
            for r in 0..2 {
                let row = nv + 2 * k + r;
                e.push((row, z + r, 1.0));
                e.push((row, z + 2, 0.05));
                e.push((row, z + 3 + r, -1.0));
                e.push((row, row, -1e-8));
            }
        }
        for i in 0..2 {
            e.push((3 * stages + i, 3 * stages + i, 4.0));
            e.push((w0 + i, w0 + i, 4.0 * stages as f64));
        }
        (dim, e)
    }

    /// Figures for docs/decisions/long-horizons.md: factor and solve times of the profile
    /// factorisation against faer's on the pendulum-shaped KKT matrix.
    #[test]
    #[ignore = "timing figures, run by hand with --profile ci --nocapture"]
    fn profile_figures() {
        for stages in [1000, 10_000, 100_000] {
            let (dim, e) = trajectory_kkt(stages);
            let (pattern, values) = setup(dim, &e);
            let mut profile = ProfileLdlt::new();
            let mut faer = FaerLdlt::new();
            let mut report = Vec::new();
            for (name, f) in [
                ("profile", &mut profile as &mut dyn SymmetricFactorization),
                ("faer", &mut faer as &mut dyn SymmetricFactorization),
            ] {
                let t = std::time::Instant::now();
                f.analyze(&pattern, &Ordering::Amd).expect("analysis");
                let analyse = t.elapsed().as_secs_f64();
                let t = std::time::Instant::now();
                let reps = 5;
                let mut inertia = Inertia::default();
                for _ in 0..reps {
                    inertia = f.factor(&values).expect("factor");
                }
                let factor = t.elapsed().as_secs_f64() / reps as f64;
                let mut rhs = vec![1.0; dim];
                let t = std::time::Instant::now();
                f.solve_in_place(&mut rhs).expect("solve");
                let solve = t.elapsed().as_secs_f64();
                report.push((name, f.factor_nnz(), analyse, factor, solve, inertia));
            }
            assert_eq!(report[0].5, report[1].5);
            for (name, nnz, analyse, factor, solve, _) in report {
                println!(
                    "{stages:>7} {name:<8} dim {dim:>7} nnz(L) {nnz:>9} analyse {:>8.2} ms factor {:>8.2} ms solve {:>7.2} ms",
                    analyse * 1e3,
                    factor * 1e3,
                    solve * 1e3
                );
            }
            println!(
                "{stages:>7} bandwidth {} border {}",
                profile.bandwidth(),
                profile.border()
            );
        }
    }

    #[test]
    fn refactor_on_the_same_pattern_and_reject_bad_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (dim, e) = banded_plus_border(&mut rng, 40, 2, 1, true);
        let (pattern, mut values) = setup(dim, &e);
        let mut f = ProfileLdlt::new();
        assert_eq!(f.factor(&values), Err(LinsolveError::NotFactored));
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").positive, dim);
        for v in values.iter_mut() {
            *v = -*v;
        }
        assert_eq!(f.factor(&values).expect("factor").negative, dim);
        values[0] = f64::NAN;
        assert!(matches!(
            f.factor(&values),
            Err(LinsolveError::NonFinite { index: 0, .. })
        ));
        assert!(f.solve_in_place(&mut vec![0.0; dim]).is_err());
        assert!(
            f.analyze(&pattern, &Ordering::Custom(vec![0; dim]))
                .is_err()
        );
        assert!(f.factor(&values[..3]).is_err());
    }

    #[test]
    fn a_zero_pivot_is_reported() {
        // [[0, 1], [1, 0]] in the natural order has a zero first pivot.
        let e = [(0, 1, 1.0), (0, 0, 0.0), (1, 1, 0.0)];
        let (pattern, values) = setup(2, &e);
        let mut f = ProfileLdlt::new();
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").zero, 1);
        assert!(f.solve_in_place(&mut [1.0, 1.0]).is_err());
    }
}
