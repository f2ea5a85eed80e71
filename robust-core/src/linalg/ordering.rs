//! Elimination orderings of a symmetric matrix.
//!
//! In: a [`SymmetricPattern`]. Out: the [`Ordering`] a factorisation is asked for (AMD,
//! natural, or a given permutation, validated before use) and the band ordering
//! ([`band_ordering`]: reverse Cuthill-McKee with the rows of high degree last, the border)
//! that the band backend factors in.

use serde::{Deserialize, Serialize};

use super::factor::LinsolveError;
use super::pattern::{Grouping, SymmetricPattern, group_by_key};

/// Fill-reducing ordering of a symmetric matrix, computed once per pattern.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Ordering {
    /// Approximate minimum degree (faer's AMD).
    #[default]
    Amd,
    /// The matrix's own order.
    Natural,
    /// A given permutation: `perm[k]` is the original index eliminated `k`-th.
    Custom(Vec<usize>),
}

/// A row is in the dense border when its degree exceeds this many times the average (and 16).
const DENSE_FACTOR: usize = 8;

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

/// Checks that `perm` is a permutation of `0..n`.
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
