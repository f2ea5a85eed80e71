//! Expansion: a checked [`ModelDef`] in, the generated items out: the parameter struct, its
//! `Default`, the sizes `NX` / `NU`, and `impl ::robust_core::Model<NX, NU>`.

use proc_macro2::{Literal, Span, TokenStream};
use quote::{format_ident, quote, quote_spanned};

use syn::spanned::Spanned;
use syn::visit_mut::VisitMut;
use syn::{Expr, Ident, Stmt};

use crate::check::{ModelDef, Var};
use crate::rewrite::rewrite;

/// Generate the code of a model.
pub fn expand(mut def: ModelDef) -> TokenStream {
    let param_names: Vec<String> = def.params.iter().map(|p| p.ident.to_string()).collect();
    rewrite(&mut def.body, &param_names);
    let ModelDef {
        attrs,
        doc_attrs,
        doc,
        vis,
        ident,
        states,
        controls,
        params,
        body,
    } = def;

    let nx = states.len();
    let nu = controls.len();
    let name = ident.to_string();

    // The struct: its own docs, then a summary of its variables.
    let summary = format!(
        "States: {}.\n\nControls: {}.",
        var_list(&states),
        if controls.is_empty() {
            "none".to_string()
        } else {
            var_list(&controls)
        }
    );
    let summary_sep = if doc_attrs.is_empty() {
        quote!()
    } else {
        quote!(#[doc = ""])
    };
    let fields = params.iter().map(|p| {
        let field = &p.ident;
        let doc_attrs = &p.doc_attrs;
        let unit = if p.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", p.unit)
        };
        let extra = format!("Default: {:?}{unit}.", p.default);
        let sep = if doc_attrs.is_empty() {
            quote!()
        } else {
            quote!(#[doc = ""])
        };
        quote! {
            #(#doc_attrs)*
            #sep
            #[doc = #extra]
            pub #field: f64
        }
    });
    let defaults = params.iter().map(|p| {
        let field = &p.ident;
        let value = float_tokens(p.default, p.default_span);
        quote!(#field: #value)
    });

    // The static description.
    let var_infos = |vars: &[Var]| {
        let items = vars.iter().map(|v| {
            let n = v.ident.to_string();
            let unit = &v.unit;
            let lower = float_tokens(v.lower, Span::call_site());
            let upper = float_tokens(v.upper, Span::call_site());
            quote! {
                ::robust_core::VarInfo { name: #n, unit: #unit, lower: #lower, upper: #upper }
            }
        });
        quote!(&[#(#items),*])
    };
    let state_infos = var_infos(&states);
    let control_infos = var_infos(&controls);
    let param_infos = params.iter().map(|p| {
        let n = p.ident.to_string();
        let unit = &p.unit;
        let default = float_tokens(p.default, Span::call_site());
        let pdoc = &p.doc;
        quote! {
            ::robust_core::ParamInfo { name: #n, default: #default, unit: #unit, doc: #pdoc }
        }
    });

    let param_fields: Vec<_> = params.iter().map(|p| &p.ident).collect();
    let set_param = if params.is_empty() {
        quote! {
            let _ = value;
            ::core::result::Result::Err(::robust_core::model::unknown_parameter(
                <Self as ::robust_core::Model<#nx, #nu>>::info(),
                name,
            ))
        }
    } else {
        quote! {
            let slot = match name {
                #(#param_names => &mut self.#param_fields,)*
                _ => {
                    return ::core::result::Result::Err(::robust_core::model::unknown_parameter(
                        <Self as ::robust_core::Model<#nx, #nu>>::info(),
                        name,
                    ))
                }
            };
            if !value.is_finite() {
                return ::core::result::Result::Err(
                    ::robust_core::ModelError::NonFiniteParameter {
                        name: ::std::string::ToString::to_string(name),
                        value,
                    },
                );
            }
            *slot = value;
            ::core::result::Result::Ok(())
        }
    };

    // Bindings of the dynamics: states and controls by name, parameters as `f64` (the rewriting
    // puts them on the right of every operation with a dual number).
    let x = format_ident!("__x", span = Span::mixed_site());
    let u = format_ident!("__u", span = Span::mixed_site());
    let lift = format_ident!("__lift", span = Span::mixed_site());
    let state_names = states.iter().map(|s| &s.ident);
    let control_names = controls.iter().map(|c| &c.ident);
    let param_bindings = params.iter().map(|p| {
        let field = &p.ident;
        quote_spanned!(field.span()=> let #field: f64 = self.#field;)
    });
    let mut body = body;
    lift_tail(&mut body, &lift);

    quote! {
        #(#doc_attrs)*
        #summary_sep
        #[doc = #summary]
        #(#attrs)*
        #[derive(Debug, Clone, Copy, PartialEq)]
        #vis struct #ident {
            #(#fields,)*
        }

        impl ::core::default::Default for #ident {
            fn default() -> Self {
                Self { #(#defaults,)* }
            }
        }

        impl #ident {
            /// Number of states.
            pub const NX: usize = #nx;
            /// Number of controls.
            pub const NU: usize = #nu;
        }

        impl ::robust_core::Model<#nx, #nu> for #ident {
            fn info() -> &'static ::robust_core::ModelInfo {
                static INFO: ::robust_core::ModelInfo = ::robust_core::ModelInfo {
                    name: #name,
                    doc: #doc,
                    states: #state_infos,
                    controls: #control_infos,
                    params: &[#(#param_infos),*],
                };
                &INFO
            }

            fn params(&self) -> ::std::vec::Vec<f64> {
                ::std::vec![#(self.#param_fields),*]
            }

            fn set_param(
                &mut self,
                name: &str,
                value: f64,
            ) -> ::core::result::Result<(), ::robust_core::ModelError> {
                #set_param
            }

            #[allow(unused_variables, unused_parens, non_snake_case)]
            fn dynamics<D: ::robust_core::Scalar>(&self, #x: &[D; #nx], #u: &[D; #nu]) -> [D; #nx] {
                /// A derivative written as an `f64` expression of parameters, or as a `D`.
                #[inline(always)]
                fn #lift<D, T: ::core::convert::Into<D>>(v: T) -> D {
                    v.into()
                }
                let [#(#state_names),*]: [D; #nx] = *#x;
                let [#(#control_names),*]: [D; #nu] = *#u;
                #(#param_bindings)*
                #(#body)*
            }
        }
    }
}

/// Wrap each element of the array literals the body can return in `lift(..)`, so that an
/// element that is an `f64` expression of parameters alone (`[v, -g]`) still makes a `[D; NX]`.
/// The arrays are those `check` counts: the tail, through `if`, `match` and blocks, and every
/// `return [..]` outside closures and nested items.
fn lift_tail(body: &mut [Stmt], lift: &Ident) {
    lift_block_tail(body, lift);
    let mut returns = LiftReturns(lift);
    for stmt in body {
        returns.visit_stmt_mut(stmt);
    }
}

fn lift_block_tail(body: &mut [Stmt], lift: &Ident) {
    if let Some(Stmt::Expr(tail, None)) = body.last_mut() {
        lift_arrays(tail, lift);
    }
}

fn lift_arrays(expr: &mut Expr, lift: &Ident) {
    match expr {
        Expr::Array(array) => {
            for elem in array.elems.iter_mut() {
                let span = elem.span();
                *elem = syn::parse_quote_spanned!(span=> #lift(#elem));
            }
        }
        Expr::Block(b) => lift_block_tail(&mut b.block.stmts, lift),
        Expr::Paren(p) => lift_arrays(&mut p.expr, lift),
        Expr::If(i) => {
            lift_block_tail(&mut i.then_branch.stmts, lift);
            if let Some((_, else_branch)) = &mut i.else_branch {
                lift_arrays(else_branch, lift);
            }
        }
        Expr::Match(m) => {
            for arm in &mut m.arms {
                lift_arrays(&mut arm.body, lift);
            }
        }
        _ => {}
    }
}

/// The `return` expressions of the dynamics function itself.
struct LiftReturns<'a>(&'a Ident);

impl VisitMut for LiftReturns<'_> {
    fn visit_expr_return_mut(&mut self, ret: &mut syn::ExprReturn) {
        if let Some(value) = &mut ret.expr {
            lift_arrays(value, self.0);
            self.visit_expr_mut(value);
        }
    }
    // A `return` inside a closure or a nested item returns from that, not from the dynamics.
    fn visit_expr_closure_mut(&mut self, _: &mut syn::ExprClosure) {}
    fn visit_item_mut(&mut self, _: &mut syn::Item) {}
}

/// "`theta` (rad), `omega` (rad/s, in [-20, 20])".
fn var_list(vars: &[Var]) -> String {
    vars.iter()
        .map(|v| {
            let mut extra = Vec::new();
            if !v.unit.is_empty() {
                extra.push(v.unit.clone());
            }
            if v.lower.is_finite() || v.upper.is_finite() {
                extra.push(format!("in [{}, {}]", v.lower, v.upper));
            }
            if extra.is_empty() {
                format!("`{}`", v.ident)
            } else {
                format!("`{}` ({})", v.ident, extra.join(", "))
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// An `f64` value as tokens: a literal, a negated literal, or an infinity constant.
fn float_tokens(value: f64, span: Span) -> TokenStream {
    if value == f64::INFINITY {
        quote_spanned!(span=> ::core::primitive::f64::INFINITY)
    } else if value == f64::NEG_INFINITY {
        quote_spanned!(span=> ::core::primitive::f64::NEG_INFINITY)
    } else {
        let mut lit = Literal::f64_suffixed(value.abs());
        lit.set_span(span);
        if value.is_sign_negative() {
            quote_spanned!(span=> -#lit)
        } else {
            quote!(#lit)
        }
    }
}
