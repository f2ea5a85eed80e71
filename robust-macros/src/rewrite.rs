//! Constant rewriting: the dynamics body and the parameter names in, the same body out with
//! every binary expression whose left operand is an `f64` constant turned around so that it
//! compiles for a generic scalar `D`.
//!
//! `D` implements `D op f64` but `f64 op D` cannot be implemented for a generic `D`, so:
//!
//! | written    | becomes                          |
//! |------------|----------------------------------|
//! | `c * x`    | `x * c`                          |
//! | `c + x`    | `x + c`                          |
//! | `c - x`    | `-(x) + c`                       |
//! | `c / x`    | `DualNum::recip(&(x)) * c`       |
//! | `c < x` .. | `x > c` (all six comparisons)    |
//!
//! (`c` is parenthesised when it is itself an operation, so that `m * g * l * x` becomes
//! `x * (m * g * l)`: one product in `f64`, one with the dual number.)
//!
//! A constant is a float literal (`2.0`, `1e-3`), a standard float constant (`PI`,
//! `std::f64::consts::FRAC_PI_2`, ...), a parameter (bound as a plain `f64`, so that products
//! with it cost an `f64` product per derivative part rather than a dual-by-dual product), a
//! field of `self`, a local bound by `let` to a constant (`let inertia = m * l * l;`), a cast
//! `.. as f64`, a method call on a constant with constant or integer arguments (`l.powi(2)`),
//! or negations, parentheses and arithmetic of those. Constant-only expressions are left alone
//! (they are `f64` arithmetic), and every rewriting is also valid when `x` is an `f64` or when
//! `c` turns out to be a `D` (a local shadowed in a way the tracking does not follow), so
//! plain `f64` code in the body (or in a nested helper) keeps working. Integer literals are
//! never touched (`1 - n` stays integer arithmetic).

use std::collections::HashSet;

use proc_macro2::Span;
use quote::quote_spanned;
use syn::spanned::Spanned;
use syn::visit::{self, Visit};
use syn::visit_mut::{self, VisitMut};
use syn::{BinOp, Block, Expr, Lit, Local, Pat, PatIdent, Stmt, Type, UnOp, parse_quote_spanned};

/// Rewrite the constants of every statement in place; `params` are the names bound as `f64`.
pub fn rewrite(body: &mut [Stmt], params: &[String]) {
    let mut visitor = Rewriter {
        constants: params.iter().cloned().collect(),
    };
    for stmt in body {
        visitor.visit_stmt_mut(stmt);
    }
}

/// The rewriting visitor, with the names that are `f64` constants at the current point.
struct Rewriter {
    constants: HashSet<String>,
}

impl VisitMut for Rewriter {
    fn visit_expr_mut(&mut self, expr: &mut Expr) {
        // Children first, so nested expressions are already in their final form.
        visit_mut::visit_expr_mut(self, expr);
        if let Expr::Binary(bin) = expr
            && self.is_constant(&bin.left)
            && !self.is_constant(&bin.right)
            && let Some(new) = turn_around(&bin.op, &bin.left, &bin.right, bin.span())
        {
            *expr = new;
        }
    }

    fn visit_block_mut(&mut self, block: &mut Block) {
        // A block's `let`s end with it.
        let outer = self.constants.clone();
        visit_mut::visit_block_mut(self, block);
        self.constants = outer;
    }

    fn visit_local_mut(&mut self, local: &mut Local) {
        // The initialiser first: the names it binds are not in scope there.
        if let Some(init) = &mut local.init {
            self.visit_expr_mut(&mut init.expr);
            if let Some((_, diverge)) = &mut init.diverge {
                self.visit_expr_mut(diverge);
            }
        }
        let init = local.init.as_ref().map(|i| &*i.expr);
        self.bind(&local.pat, init);
    }
}

impl Rewriter {
    /// Record which names `pat` binds to constants and which to anything else.
    fn bind(&mut self, pat: &Pat, init: Option<&Expr>) {
        match pat {
            Pat::Ident(p) if p.subpat.is_none() => {
                let name = p.ident.to_string();
                if init.is_some_and(|e| self.is_constant(e)) {
                    self.constants.insert(name);
                } else {
                    self.constants.remove(&name);
                }
            }
            Pat::Type(t) if is_f64(&t.ty) => {
                if let Pat::Ident(p) = &*t.pat {
                    self.constants.insert(p.ident.to_string());
                } else {
                    self.bind(&t.pat, init);
                }
            }
            Pat::Type(t) => self.bind(&t.pat, None),
            Pat::Tuple(t) => match init.map(strip_parens) {
                Some(Expr::Tuple(values)) if values.elems.len() == t.elems.len() => {
                    for (p, v) in t.elems.iter().zip(&values.elems) {
                        self.bind(p, Some(v));
                    }
                }
                _ => t.elems.iter().for_each(|p| self.bind(p, None)),
            },
            _ => {
                let mut names = BoundNames(Vec::new());
                names.visit_pat(pat);
                for name in names.0 {
                    self.constants.remove(&name);
                }
            }
        }
    }

    /// Whether `expr` is an `f64` constant (see the module documentation).
    fn is_constant(&self, expr: &Expr) -> bool {
        match expr {
            Expr::Lit(lit) => matches!(&lit.lit, Lit::Float(f) if f.suffix() != "f32"),
            Expr::Unary(u) => matches!(u.op, UnOp::Neg(_)) && self.is_constant(&u.expr),
            Expr::Paren(p) => self.is_constant(&p.expr),
            Expr::Group(g) => self.is_constant(&g.expr),
            Expr::Binary(b) => {
                matches!(
                    b.op,
                    BinOp::Add(_) | BinOp::Sub(_) | BinOp::Mul(_) | BinOp::Div(_)
                ) && self.is_constant(&b.left)
                    && self.is_constant(&b.right)
            }
            Expr::Path(p) => {
                p.qself.is_none()
                    && (p
                        .path
                        .get_ident()
                        .is_some_and(|i| self.constants.contains(&i.to_string()))
                        || p.path.segments.last().is_some_and(|s| {
                            FLOAT_CONSTANTS.contains(&s.ident.to_string().as_str())
                        }))
            }
            Expr::Field(f) => {
                matches!(&*f.base, Expr::Path(p) if p.path.is_ident("self"))
            }
            Expr::Cast(c) => is_f64(&c.ty),
            Expr::MethodCall(m) => {
                self.is_constant(&m.receiver) && m.args.iter().all(|a| self.is_argument(a))
            }
            _ => false,
        }
    }

    /// A constant or an integer literal (`powi(2)`).
    fn is_argument(&self, expr: &Expr) -> bool {
        matches!(expr, Expr::Lit(lit) if matches!(lit.lit, Lit::Int(_))) || self.is_constant(expr)
    }
}

/// The names a pattern binds.
struct BoundNames(Vec<String>);

impl<'a> Visit<'a> for BoundNames {
    fn visit_pat_ident(&mut self, p: &'a PatIdent) {
        self.0.push(p.ident.to_string());
        visit::visit_pat_ident(self, p);
    }
}

fn strip_parens(expr: &Expr) -> &Expr {
    match expr {
        Expr::Paren(p) => strip_parens(&p.expr),
        Expr::Group(g) => strip_parens(&g.expr),
        e => e,
    }
}

/// Whether a type is written `f64`.
fn is_f64(ty: &Type) -> bool {
    matches!(ty, Type::Path(p) if p.qself.is_none() && p.path.is_ident("f64"))
}

fn turn_around(op: &BinOp, c: &Expr, x: &Expr, span: Span) -> Option<Expr> {
    let x_paren = quote_spanned!(span=> (#x));
    let c = match c {
        Expr::Binary(_) => quote_spanned!(span=> (#c)),
        c => quote_spanned!(span=> #c),
    };
    let new: Expr = match op {
        BinOp::Mul(t) => parse_quote_spanned!(span=> #x_paren #t #c),
        BinOp::Add(t) => parse_quote_spanned!(span=> #x_paren #t #c),
        BinOp::Sub(_) => parse_quote_spanned!(span=> -#x_paren + #c),
        BinOp::Div(_) => {
            parse_quote_spanned!(span=> ::robust_core::num_dual::DualNum::recip(&#x_paren) * #c)
        }
        BinOp::Lt(_) => parse_quote_spanned!(span=> #x_paren > #c),
        BinOp::Le(_) => parse_quote_spanned!(span=> #x_paren >= #c),
        BinOp::Gt(_) => parse_quote_spanned!(span=> #x_paren < #c),
        BinOp::Ge(_) => parse_quote_spanned!(span=> #x_paren <= #c),
        BinOp::Eq(t) => parse_quote_spanned!(span=> #x_paren #t #c),
        BinOp::Ne(t) => parse_quote_spanned!(span=> #x_paren #t #c),
        _ => return None,
    };
    Some(new)
}

/// The standard `f64` constants of `std::f64::consts`, plus the float constants of `f64` itself.
const FLOAT_CONSTANTS: &[&str] = &[
    "PI",
    "TAU",
    "E",
    "SQRT_2",
    "FRAC_1_SQRT_2",
    "FRAC_PI_2",
    "FRAC_PI_3",
    "FRAC_PI_4",
    "FRAC_PI_6",
    "FRAC_PI_8",
    "FRAC_1_PI",
    "FRAC_2_PI",
    "FRAC_2_SQRT_PI",
    "LN_2",
    "LN_10",
    "LOG2_E",
    "LOG2_10",
    "LOG10_E",
    "LOG10_2",
    "EPSILON",
];

#[cfg(test)]
mod tests {
    use super::*;
    use quote::ToTokens;

    fn rewritten(src: &str) -> String {
        let mut expr: Expr = syn::parse_str(src).expect("test expression parses");
        let mut rewriter = Rewriter {
            constants: HashSet::new(),
        };
        rewriter.visit_expr_mut(&mut expr);
        expr.to_token_stream().to_string()
    }

    /// A body rewritten with the parameters `m`, `l` and `g`.
    fn rewritten_body(src: &str) -> String {
        let block: Block = syn::parse_str(&format!("{{ {src} }}")).expect("test body parses");
        let mut stmts = block.stmts;
        rewrite(&mut stmts, &["m".into(), "l".into(), "g".into()]);
        stmts
            .iter()
            .map(|s| s.to_token_stream().to_string())
            .collect::<Vec<_>>()
            .join(" ")
    }

    #[test]
    fn turns_constants_around() {
        assert_eq!(rewritten("2.0 * x"), "(x) * 2.0");
        assert_eq!(rewritten("1.0 + x"), "(x) + 1.0");
        assert_eq!(rewritten("1.0 - x"), "- (x) + 1.0");
        assert_eq!(
            rewritten("1.0 / x"),
            ":: robust_core :: num_dual :: DualNum :: recip (& (x)) * 1.0"
        );
        assert_eq!(rewritten("0.5 < x"), "(x) > 0.5");
        assert_eq!(rewritten("-2.0 * x"), "(x) * - 2.0");
        assert_eq!(rewritten("PI * x"), "(x) * PI");
        assert_eq!(rewritten("(1.0 / 3.0) * x"), "(x) * (1.0 / 3.0)");
    }

    #[test]
    fn nested_and_untouched() {
        assert_eq!(rewritten("1.0 - 2.0 * x"), "- ((x) * 2.0) + 1.0");
        assert_eq!(rewritten("x * 2.0"), "x * 2.0");
        assert_eq!(rewritten("1.0 - 2.0"), "1.0 - 2.0");
        assert_eq!(rewritten("1 - n"), "1 - n");
        assert_eq!(rewritten("f(2.0 * y)"), "f ((y) * 2.0)");
        assert_eq!(rewritten("2.0 * 3.0 * x"), "(x) * (2.0 * 3.0)");
    }

    #[test]
    fn parameters_and_constant_locals_go_right() {
        assert_eq!(rewritten_body("m * g * l * x"), "(x) * (m * g * l)");
        assert_eq!(rewritten_body("m * l * l"), "m * l * l");
        assert_eq!(
            rewritten_body("let i = m * l * l; i * x"),
            "let i = m * l * l ; (x) * i"
        );
        assert_eq!(rewritten_body("g - x"), "- (x) + g");
        assert_eq!(rewritten_body("l.powi(2) * x"), "(x) * l . powi (2)");
        assert_eq!(rewritten_body("self.k * x"), "(x) * self . k");
        assert_eq!(rewritten_body("(n as f64) * x"), "(x) * (n as f64)");
        assert_eq!(
            rewritten_body("let (a, s) = (m * g, x.sin()); a * s"),
            "let (a , s) = (m * g , x . sin ()) ; (s) * a"
        );
    }

    #[test]
    fn rebinding_and_blocks_end_a_constant() {
        // `m` rebound to a dual: no longer turned around (both orders compile then).
        assert_eq!(
            rewritten_body("let m = x * m; m * y"),
            "let m = x * m ; m * y"
        );
        // A constant local of an inner block ends with the block.
        assert_eq!(
            rewritten_body("let k = x; { let k = 2.0; k * y }; k * y"),
            "let k = x ; { let k = 2.0 ; (y) * k } ; k * y"
        );
        assert_eq!(
            rewritten_body("let k: f64 = m.sqrt(); k * y"),
            "let k : f64 = m . sqrt () ; (y) * k"
        );
    }
}
