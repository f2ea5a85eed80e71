//! The stage factorisation against the dense matrix: inertia from the eigenvalues, solutions
//! by their residual, on random stage-structured KKT matrices with shuffled indices.

use super::*;
use crate::linalg::testing::setup;
use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How a random case is built.
#[derive(Debug, Clone, Copy)]
struct Shape {
    horizon: usize,
    border: usize,
    /// Path rows per stage (besides the initial and terminal rows).
    rows: usize,
    /// Whether every path row has a slack.
    slacks: bool,
    /// `delta_c` on the stage rows.
    dc: f64,
    /// `delta_c` on the dynamics rows.
    dc_dynamics: f64,
    /// Different diagonals on one stage's dynamics rows (as the restoration's condensed
    /// slack pairs make them): the general pair block.
    uneven: bool,
    /// Positive definite Hessian blocks (else random signs).
    definite: bool,
    /// A stage whose control is decoupled from everything: the matrix is singular.
    decoupled: Option<usize>,
    /// Two segments joined at stage `N / 2` (else one sweep).
    split: bool,
}

/// The factorisation of a case of shape `s`, in two segments where `s.split` asks.
fn factorisation<const NX: usize, const NU: usize>(s: Shape) -> StageLdlt<NX, NU> {
    let rows = if s.split { 0 } else { usize::MAX };
    StageLdlt::<NX, NU>::new(s.horizon, s.border).with_split_min_rows(rows)
}

/// A stage-structured KKT matrix as `(row, col, value)` entries and the roles of its indices,
/// which are shuffled.
fn case<const NX: usize, const NU: usize>(
    rng: &mut ChaCha8Rng,
    s: Shape,
) -> (usize, Vec<(usize, usize, f64)>, Vec<StageRole>) {
    use StageRole::*;
    let n_st = s.horizon;
    let mut roles = Vec::new();
    for k in 0..=n_st {
        roles.extend((0..NX).map(|i| State { stage: k, i }));
        if k < n_st {
            roles.extend((0..NU).map(|i| Control { stage: k, i }));
        }
    }
    roles.extend((0..s.border).map(|i| Border { i }));
    let n_rows_stage = |k: usize| s.rows + if k == 0 || k == n_st { NX } else { 0 };
    let n_path: usize = (0..=n_st).map(n_rows_stage).sum();
    let n_slack = if s.slacks { (n_st + 1) * s.rows } else { 0 };
    let slack0 = roles.len();
    let rows0 = slack0 + n_slack;
    for k in 0..n_st {
        roles.extend((0..NX).map(|i| Dynamics { stage: k, i }));
    }
    let path0 = rows0 + n_st * NX;
    for k in 0..=n_st {
        roles.extend((0..n_rows_stage(k)).map(|_| StageRow { stage: k }));
    }
    let dim = path0 + n_path;
    roles.splice(slack0..slack0, (0..n_slack).map(|_| Slack { row: 0 }));
    let mut perm: Vec<usize> = (0..dim).collect();
    for i in (1..dim).rev() {
        perm.swap(i, rng.random_range(0..=i));
    }
    let at = |k: usize, i: usize, u: bool| {
        let before: usize = k * (NX + NU);
        before + if u { NX + i } else { i }
    };
    let w = |g: usize| (n_st + 1) * NX + n_st * NU + g;
    let mut e = Vec::new();
    let sym = |e: &mut Vec<(usize, usize, f64)>, i: usize, j: usize, v: f64| {
        e.push((perm[i], perm[j], v));
    };
    let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
    // Hessian blocks of each stage, x_N's, the border's, their coupling.
    for k in 0..=n_st {
        let nz = if k < n_st { NX + NU } else { NX };
        let idx = |a: usize| {
            if a < NX {
                at(k, a, false)
            } else {
                at(k, a - NX, true)
            }
        };
        // The decoupled stage's control entries have no entries at all.
        let live = |c: usize| !(s.decoupled == Some(k) && c >= NX);
        for a in 0..nz {
            let dead = !live(a);
            for b in 0..a {
                if live(a) && live(b) {
                    sym(&mut e, idx(a), idx(b), r(-1.0, 1.0));
                }
            }
            let d = if s.definite {
                r(3.0, 5.0)
            } else {
                r(-2.0, 2.0)
            };
            if !dead {
                sym(&mut e, idx(a), idx(a), d);
            } else {
                sym(&mut e, idx(a), idx(a), 0.0);
            }
            for g in 0..s.border {
                if !dead {
                    sym(&mut e, w(g), idx(a), r(-0.5, 0.5));
                }
            }
        }
    }
    for g in 0..s.border {
        for h in 0..g {
            sym(&mut e, w(g), w(h), r(-0.5, 0.5));
        }
        let d = if s.definite {
            r(8.0, 10.0)
        } else {
            r(-2.0, 2.0)
        };
        sym(&mut e, w(g), w(g), d);
    }
    // Dynamics rows: C_k near the identity, A_k, B_k random.
    for k in 0..n_st {
        for i in 0..NX {
            let row = rows0 + k * NX + i;
            let spread = if s.uneven { 1.0 + i as f64 } else { 1.0 };
            sym(&mut e, row, row, -s.dc_dynamics * spread);
            for j in 0..NX {
                let c = if i == j { r(0.8, 1.2) } else { r(-0.1, 0.1) };
                sym(&mut e, row, at(k + 1, j, false), c);
                sym(&mut e, row, at(k, j, false), r(-1.0, 1.0));
            }
            for j in 0..NU {
                if s.decoupled != Some(k) {
                    sym(&mut e, row, at(k, j, true), r(-1.0, 1.0));
                }
            }
        }
    }
    // Stage rows: the initial rows on x_0, the terminal rows on x_N, path rows with slacks.
    let mut row = path0;
    let mut slack = slack0;
    for k in 0..=n_st {
        for q in 0..n_rows_stage(k) {
            let boundary = (k == 0 || k == n_st) && q < NX;
            sym(&mut e, row, row, -s.dc);
            if boundary {
                sym(&mut e, row, at(k, q, false), 1.0);
            } else {
                for j in 0..NX {
                    sym(&mut e, row, at(k, j, false), r(-1.0, 1.0));
                }
                if k < n_st && s.decoupled != Some(k) {
                    for j in 0..NU {
                        sym(&mut e, row, at(k, j, true), r(-1.0, 1.0));
                    }
                }
                for g in 0..s.border {
                    sym(&mut e, row, w(g), r(-0.3, 0.3));
                }
                if s.slacks {
                    sym(&mut e, slack, slack, r(0.1, 10.0));
                    sym(&mut e, row, slack, -1.0);
                    roles[slack] = Slack { row: perm[row] };
                    slack += 1;
                }
            }
            row += 1;
        }
    }
    let mut shuffled = vec![Other; dim];
    for (i, role) in roles.into_iter().enumerate() {
        shuffled[perm[i]] = role;
    }
    (dim, e, shuffled)
}

/// The dense matrix of `(row, col, value)` entries of either triangle.
fn dense(dim: usize, e: &[(usize, usize, f64)]) -> DMatrix<f64> {
    let mut m = DMatrix::<f64>::zeros(dim, dim);
    for &(i, j, v) in e {
        m[(i, j)] += v;
        if i != j {
            m[(j, i)] += v;
        }
    }
    m
}

/// Positive, negative and zero eigenvalues (zero: below `1e-10` of the largest).
fn eigen_inertia(m: &DMatrix<f64>) -> Inertia {
    let eig = m.clone().symmetric_eigen();
    let tol = 1e-10 * eig.eigenvalues.amax().max(1.0);
    crate::linalg::testing::eigenvalue_inertia(eig.eigenvalues.as_slice(), tol)
}

/// Factors the case and checks inertia and solution against the dense matrix; returns the
/// inertia the factorisation reported, the dense matrix's and the number of rows.
fn check<const NX: usize, const NU: usize>(seed: u64, s: Shape) -> (Inertia, Inertia, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (dim, e, roles) = case::<NX, NU>(&mut rng, s);
    let (pattern, values) = setup(dim, &e);
    let mut f = factorisation::<NX, NU>(s);
    f.set_roles(roles);
    f.analyze(&pattern, &Ordering::default())
        .expect("a stage structure");
    assert_eq!(f.split > 0, s.split && s.horizon >= 2);
    let inertia = f.factor(&values).unwrap();
    let m = dense(dim, &e);
    let truth = eigen_inertia(&m);
    let rows = roles_rows(&f.roles);
    if inertia.zero == 0 {
        assert_eq!(inertia, truth, "seed {seed}, {s:?}");
        let x: Vec<f64> = (0..dim).map(|i| (0.3 * i as f64 + 0.1).sin()).collect();
        let b = &m * DMatrix::from_column_slice(dim, 1, &x);
        let mut y = b.as_slice().to_vec();
        f.solve_in_place(&mut y).unwrap();
        let mut y = DMatrix::from_column_slice(dim, 1, &y);
        let ratio = |y: &DMatrix<f64>| (&m * y - &b).amax() / (m.amax() * y.amax() + b.amax());
        // Eliminating a row without a slack takes its pivot -delta_c: the elimination grows
        // by 1 / delta_c, and so may the backward error of one solve; one step of the
        // refinement the KKT system does brings it to rounding.
        let growth = 1.0 / s.dc.clamp(1e-6, 1.0);
        // Two segments: the lower one eliminates the initial rows first and carries their
        // 1 / delta_c through its stages' Schur complements (one sweep takes it into the last
        // pivot only), up to 1.2e-9 at delta_c = 1e-6 among these cases.
        let growth = if s.split { 10.0 * growth } else { growth };
        let first = ratio(&y);
        assert!(
            first < 1e-15 * growth,
            "seed {seed}, {s:?}: residual ratio {first:e}"
        );
        let mut r = (&b - &m * &y).as_slice().to_vec();
        f.solve_in_place(&mut r).unwrap();
        y += DMatrix::from_column_slice(dim, 1, &r);
        let refined = ratio(&y);
        assert!(
            refined < 1e-15,
            "seed {seed}, {s:?}: residual ratio {refined:e} after one refinement"
        );
    } else {
        let mut y = vec![0.0; dim];
        assert_eq!(f.solve_in_place(&mut y), Err(LinsolveError::NotFactored));
    }
    (inertia, truth, rows)
}

/// The constraint rows among the roles.
fn roles_rows(roles: &[StageRole]) -> usize {
    roles
        .iter()
        .filter(|r| matches!(r, StageRole::Dynamics { .. } | StageRole::StageRow { .. }))
        .count()
}

const BASE: Shape = Shape {
    horizon: 5,
    border: 2,
    rows: 1,
    slacks: true,
    dc: 1e-6,
    dc_dynamics: 1e-6,
    uneven: false,
    definite: true,
    decoupled: None,
    split: false,
};

#[test]
fn definite_stages_give_the_dense_inertia_and_solution() {
    for seed in 0..20 {
        for (got, truth, rows) in [
            check::<2, 1>(seed, BASE),
            check::<3, 2>(seed, Shape { border: 6, ..BASE }),
            check::<2, 1>(seed, Shape { border: 0, ..BASE }),
        ] {
            assert_eq!((got, got.negative), (truth, rows), "seed {seed}");
        }
    }
}

#[test]
fn indefinite_stages_give_the_dense_inertia_and_solution() {
    // Random signs in the Hessian blocks move the inertia away from the KKT's (n, m, 0), what
    // the interior-point method's correction reacts to: the count must be the true one.
    let mut moved = 0;
    for seed in 0..60 {
        let s = Shape {
            definite: false,
            rows: 2,
            ..BASE
        };
        for (got, truth, rows) in [
            check::<2, 1>(seed, s),
            check::<3, 2>(seed, Shape { border: 6, ..s }),
        ] {
            assert_eq!(got, truth, "seed {seed}");
            moved += usize::from(got.negative != rows);
        }
    }
    assert!(
        moved > 60,
        "only {moved} of 120 cases had a wrong KKT inertia"
    );
}

#[test]
fn a_zero_delta_c_on_the_dynamics_is_factored() {
    // The pair blocks take delta_c = 0 on the dynamics rows; rows of one stage without a
    // slack (the initial and terminal rows) need it, and report a zero pivot without it, so
    // that the interior-point method regularises with delta_c.
    for seed in 0..20 {
        let s = Shape {
            dc_dynamics: 0.0,
            ..BASE
        };
        let (got, truth, _) = check::<2, 1>(seed, s);
        assert_eq!((got, got.zero), (truth, 0), "seed {seed}");
        let s = Shape { dc: 0.0, ..s };
        let (got, _, _) = check::<2, 1>(seed, s);
        assert_eq!(got.zero, 1, "seed {seed}");
    }
}

#[test]
fn a_singular_stage_stops_at_a_zero_pivot() {
    for seed in 0..10 {
        let s = Shape {
            decoupled: Some(2),
            ..BASE
        };
        let (got, truth, _) = check::<2, 1>(seed, s);
        assert!(truth.zero >= 1, "seed {seed}: the case is singular");
        assert_eq!(got.zero, 1, "seed {seed}");
    }
}

#[test]
fn an_entry_across_two_stages_is_refused() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (dim, mut e, roles) = case::<2, 1>(&mut rng, BASE);
    let x0 = roles
        .iter()
        .position(|r| *r == StageRole::State { stage: 0, i: 0 })
        .unwrap();
    let x2 = roles
        .iter()
        .position(|r| *r == StageRole::State { stage: 2, i: 1 })
        .unwrap();
    e.push((x2, x0, 0.5));
    let (pattern, _) = setup(dim, &e);
    let mut f = StageLdlt::<2, 1>::new(BASE.horizon, BASE.border);
    f.set_roles(roles.clone());
    let err = f.analyze(&pattern, &Ordering::default()).unwrap_err();
    assert!(matches!(err, LinsolveError::NoStageStructure(_)), "{err}");
    // A missing control entry (a fixed variable) is refused too.
    let mut short = roles;
    let u = short
        .iter()
        .position(|r| *r == StageRole::Control { stage: 1, i: 0 })
        .unwrap();
    short[u] = StageRole::Other;
    f.set_roles(short);
    assert!(f.analyze(&pattern, &Ordering::default()).is_err());
}

#[test]
fn uneven_dynamics_diagonals_take_the_general_pair_block() {
    for seed in 0..20 {
        for definite in [true, false] {
            let s = Shape {
                uneven: true,
                definite,
                ..BASE
            };
            let (got, truth, _) = check::<2, 1>(seed, s);
            assert_eq!(got, truth, "seed {seed}");
            let (got, truth, _) = check::<3, 2>(seed, Shape { border: 6, ..s });
            assert_eq!(got, truth, "seed {seed}");
        }
    }
}

/// The case factored twice, without and with the early stop: both inertias, the dense
/// matrix's, the constraint rows and the dimension.
fn factor_stopping_early<const NX: usize, const NU: usize>(
    seed: u64,
    s: Shape,
) -> (Inertia, Inertia, Inertia, usize, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (dim, e, roles) = case::<NX, NU>(&mut rng, s);
    let (pattern, values) = setup(dim, &e);
    let mut f = factorisation::<NX, NU>(s);
    f.set_roles(roles);
    f.analyze(&pattern, &Ordering::default()).unwrap();
    let full = f.factor(&values).unwrap();
    f.set_stop_early(true);
    let early = f.factor(&values).unwrap();
    let truth = eigen_inertia(&dense(dim, &e));
    (full, early, truth, roles_rows(&f.roles), dim)
}

#[test]
fn the_early_stop_ends_only_factorisations_of_a_wrong_inertia() {
    // The rows' diagonal is negative (delta_c > 0), as the early stop needs. A right inertia
    // is counted in full; a wrong one may stop short of the dimension, where it shows more
    // negative pivots than the constraint rows taken: the count is not the right one, which
    // is all an inertia correction asks.
    let (mut wrong, mut stopped) = (0, 0);
    for (seed, split) in (0..40).flat_map(|seed| [(seed, false), (seed, true)]) {
        for definite in [true, false] {
            let s = Shape {
                horizon: 12,
                definite,
                rows: 2,
                split,
                ..BASE
            };
            let (full, early, truth, rows, dim) = factor_stopping_early::<2, 1>(seed, s);
            assert_eq!(full, truth, "seed {seed}");
            let taken = early.positive + early.negative + early.zero;
            if truth.negative == rows && truth.zero == 0 {
                assert_eq!(early, full, "seed {seed}: a right inertia in full");
            } else {
                wrong += 1;
                let right = Inertia {
                    positive: dim - rows,
                    negative: rows,
                    zero: 0,
                };
                assert_ne!(early, right, "seed {seed}");
                if taken < dim {
                    stopped += 1;
                    assert_eq!(early.zero, 0, "seed {seed}: stopped, not singular");
                }
            }
        }
    }
    assert!(
        wrong > 20 && stopped > wrong / 2,
        "{stopped} of {wrong} stopped early"
    );
}

#[test]
fn two_segments_give_the_dense_inertia_and_solution() {
    // The lower segment eliminates forward (z_k, then lambda_{k+1}), the upper one backward,
    // joined at x_{N/2}: other pivots, the same inertia, a solution to rounding.
    for seed in 0..20 {
        for (horizon, definite, uneven) in [(2, true, false), (3, false, false), (8, true, true)] {
            for rows in [1, 2] {
                let s = Shape {
                    horizon,
                    definite,
                    uneven,
                    rows,
                    split: true,
                    ..BASE
                };
                let (got, truth, _) = check::<2, 1>(seed, s);
                assert_eq!(got, truth, "seed {seed}, {s:?}");
                let (got, truth, _) = check::<3, 2>(seed, Shape { border: 6, ..s });
                assert_eq!(got, truth, "seed {seed}, {s:?}");
                let (got, truth, _) = check::<2, 1>(seed, Shape { border: 0, ..s });
                assert_eq!(got, truth, "seed {seed}, {s:?}");
            }
        }
        let s = Shape {
            decoupled: Some(1),
            split: true,
            ..BASE
        };
        let (got, truth, _) = check::<2, 1>(seed, s);
        assert!(truth.zero >= 1 && got.zero == 1, "seed {seed}: singular");
    }
}

#[test]
fn two_segments_give_the_same_bits_on_one_thread_and_on_two() {
    let s = Shape {
        horizon: 40,
        split: true,
        ..BASE
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (dim, e, roles) = case::<2, 1>(&mut rng, s);
    let (pattern, values) = setup(dim, &e);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut f = factorisation::<2, 1>(s);
            f.set_roles(roles.clone());
            f.analyze(&pattern, &Ordering::default()).unwrap();
            let inertia = f.factor(&values).unwrap();
            let mut y: Vec<f64> = (0..dim).map(|i| (0.7 * i as f64).cos()).collect();
            f.solve_in_place(&mut y).unwrap();
            (inertia, y.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.0.zero, 0);
    assert_eq!(one, two);
}

#[test]
fn a_factorisation_after_another_gives_the_bits_of_a_fresh_one() {
    // The factorisation gathers every place of its block storage from the values (zero where
    // no entry reaches): nothing of the previous values is left, in one sweep or two segments.
    for split in [false, true] {
        let s = Shape {
            horizon: 12,
            rows: 2,
            slacks: true,
            split,
            ..BASE
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (dim, e, roles) = case::<2, 1>(&mut rng, s);
        let (pattern, values) = setup(dim, &e);
        let other: Vec<f64> = values.iter().map(|v| 3.0 * v - 0.25).collect();
        let run = |f: &mut StageLdlt<2, 1>, values: &[f64]| {
            let inertia = f.factor(values).unwrap();
            let mut y: Vec<f64> = (0..dim).map(|i| (0.7 * i as f64).cos()).collect();
            f.solve_in_place(&mut y).unwrap();
            (inertia, y.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        };
        let analysed = || {
            let mut f = factorisation::<2, 1>(s);
            f.set_roles(roles.clone());
            f.analyze(&pattern, &Ordering::default()).unwrap();
            f
        };
        let mut reused = analysed();
        reused.factor(&other).unwrap();
        let (again, fresh) = (run(&mut reused, &values), run(&mut analysed(), &values));
        assert_eq!(again.0.zero, 0, "split {split}");
        assert_eq!(again, fresh, "split {split}");
    }
}
