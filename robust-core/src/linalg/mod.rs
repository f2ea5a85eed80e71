//! The linear algebra under the interior-point solver.
//!
//! In: vectors. Out: dot products, norms and the finiteness test ([`vector`]) that the solver
//! and the factorisations share.

pub mod vector;
