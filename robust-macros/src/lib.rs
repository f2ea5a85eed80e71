//! The `model!` macro: a robot's states, controls, parameters and continuous dynamics in, a
//! struct implementing `robust_core::Model<NX, NU>` out.
//!
//! The crate is laid out like `serde_derive`: `parse` reads the tokens into a
//! loose tree, `check` validates it and reports every mistake at its span, `rewrite` turns
//! `f64`-first constants around so the body compiles for a generic scalar, and `expand`
//! generates the code. Use it through the re-export `robust_core::model!`.

use proc_macro::TokenStream;

mod check;
mod expand;
mod parse;
mod rewrite;

/// Define a robot: a struct of `f64` parameters implementing `robust_core::Model<NX, NU>`.
///
/// ```
/// use robust_core::Model;
///
/// robust_core::model! {
///     /// A pendulum with viscous friction.
///     pub struct Pendulum {
///         state theta "rad",
///         state omega "rad/s" in [-20.0, 20.0],
///         control torque "N m" in [-1.7, 1.7],
///         /// Bob mass.
///         param m: f64 = 1.0 "kg",
///         param l = 0.5 "m",
///         param b = 0.1 "N m s",
///         param g = 9.81 "m/s^2",
///     }
///     dynamics {
///         let inertia = m * l * l;
///         [omega, (torque - b * omega - m * g * l * theta.sin()) / inertia]
///     }
/// }
///
/// let mut pendulum = Pendulum::default();
/// pendulum.set_param("b", 0.0)?;
/// let f = pendulum.dynamics(&[std::f64::consts::FRAC_PI_2, 0.0], &[0.0]);
/// assert!((f[1] + 9.81 / 0.5).abs() < 1e-12);
/// assert_eq!(Pendulum::info().controls[0].upper, 1.7);
/// # Ok::<(), robust_core::ModelError>(())
/// ```
///
/// Items, separated by commas, each optionally preceded by doc comments:
///
/// * `state name ["unit"] [in [lower, upper]]`, `control name ["unit"] [in [lower, upper]]`:
///   bounds are numeric literals or `f64::INFINITY` / `f64::NEG_INFINITY`;
/// * `param name [: f64] = default ["unit"]`: the default is a numeric literal; each parameter
///   becomes a `pub f64` field with that doc comment.
///
/// Inside `dynamics { ... }` (generic over the scalar `D: robust_core::Scalar`) every state and
/// control is a local `D` of its name and every parameter a local `f64` of its current value;
/// `self` is the model. The body ends with one expression per state derivative, usually an
/// array literal `[..]` (whose elements may also be `f64` expressions of parameters alone, such
/// as `-g`). Plain Rust works: `let`, `if`, `match`, loops, calls to helpers generic over
/// `D: Scalar`. Since `f64 op D` cannot compile for a generic `D`, a binary expression whose
/// left operand is an `f64` constant is turned around (`2.0 * x` -> `x * 2.0`,
/// `m * g * x` -> `x * (m * g)`, `1.0 - x` -> `-(x) + 1.0`, `1.0 / x` -> `recip(x) * 1.0`,
/// `0.0 < x` -> `x > 0.0`), where a constant is a float literal, a standard constant such as
/// `PI`, a parameter, a field of `self`, a local bound by `let` to a constant
/// (`let inertia = m * l * l;`), a cast `as f64`, a method call on a constant (`l.powi(2)`),
/// or arithmetic of those. Products of parameters are so computed once in `f64`, and each
/// product of a parameter with a dual number scales its parts by an `f64`. Where a `D` is
/// required of a parameter (an argument of a helper taking `D`), write `D::from(m)`.
///
/// Mistakes are compile errors at their span: an unknown item kind, a name that is not an
/// identifier, duplicate names, a parameter that is not `f64` or whose default is not a numeric
/// literal, a lower bound above the upper one, no states, no dynamics, or an array literal of
/// derivatives whose length differs from the number of states.
#[proc_macro]
pub fn model(input: TokenStream) -> TokenStream {
    parse::parse(input.into())
        .and_then(check::check)
        .map(expand::expand)
        .unwrap_or_else(syn::Error::into_compile_error)
        .into()
}
