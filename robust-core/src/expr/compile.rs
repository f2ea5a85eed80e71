//! Expression tree to flat instruction list, and its evaluation over any [`Scalar`].
//!
//! In: an [`Ast`] and the names it may use ([`Names`]: states, controls, parameters with their
//! current values). Out: a [`Program`], a postfix instruction list for a small stack machine in
//! which every parameter and every constant subexpression is already folded into one number, or
//! an [`ExprError`] for an unknown name, an unknown function or a wrong number of arguments.
//! [`Program::eval`] runs the list over `f64` or a dual number: one pass, no recursion, no
//! allocation once the stack has grown to the program's depth.

use super::ExprError;
use super::parse::{Ast, BinaryOp};
use crate::model::Scalar;

/// The names an expression may use, in slot order.
#[derive(Debug, Clone, Copy)]
pub struct Names<'a> {
    /// State names (`x[i]`).
    pub states: &'a [String],
    /// Control names (`u[j]`).
    pub controls: &'a [String],
    /// Parameter names and their values (folded in as constants).
    pub params: &'a [(String, f64)],
}

impl Names<'_> {
    fn resolve(&self, name: &str) -> Option<Node> {
        let position = |list: &[String]| list.iter().position(|n| n == name);
        if let Some(i) = position(self.states) {
            return Some(Node::X(i));
        }
        if let Some(j) = position(self.controls) {
            return Some(Node::U(j));
        }
        if let Some((_, v)) = self.params.iter().find(|(n, _)| n == name) {
            return Some(Node::Const(*v));
        }
        (name == "pi").then_some(Node::Const(std::f64::consts::PI))
    }

    fn known(&self) -> String {
        let mut all: Vec<&str> = self.states.iter().map(String::as_str).collect();
        all.extend(self.controls.iter().map(String::as_str));
        all.extend(self.params.iter().map(|(n, _)| n.as_str()));
        all.push("pi");
        all.join(", ")
    }
}

/// The one-argument functions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Function {
    /// `sin`.
    Sin,
    /// `cos`.
    Cos,
    /// `tan`.
    Tan,
    /// `exp`.
    Exp,
    /// `log` (natural).
    Log,
    /// `sqrt`.
    Sqrt,
    /// `tanh`.
    Tanh,
    /// `abs`.
    Abs,
}

impl Function {
    fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "sin" => Function::Sin,
            "cos" => Function::Cos,
            "tan" => Function::Tan,
            "exp" => Function::Exp,
            "log" | "ln" => Function::Log,
            "sqrt" => Function::Sqrt,
            "tanh" => Function::Tanh,
            "abs" => Function::Abs,
            _ => return None,
        })
    }

    #[inline]
    fn apply<D: Scalar>(self, a: D) -> D {
        match self {
            Function::Sin => a.sin(),
            Function::Cos => a.cos(),
            Function::Tan => a.tan(),
            Function::Exp => a.exp(),
            Function::Log => a.ln(),
            Function::Sqrt => a.sqrt(),
            Function::Tanh => a.tanh(),
            Function::Abs => a.abs(),
        }
    }
}

/// Two-operand operations (infix operators, `pow`, `min`, `max`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Binary {
    /// `a + b`.
    Add,
    /// `a - b`.
    Sub,
    /// `a * b`.
    Mul,
    /// `a / b`.
    Div,
    /// `a ^ b` with both operands variable.
    Pow,
    /// The smaller operand (the first on a tie), with its derivatives.
    Min,
    /// The larger operand (the first on a tie), with its derivatives.
    Max,
}

impl Binary {
    #[inline]
    fn apply<D: Scalar>(self, a: D, b: D) -> D {
        match self {
            Binary::Add => a + b,
            Binary::Sub => a - b,
            Binary::Mul => a * b,
            Binary::Div => a / b,
            Binary::Pow => a.powd(b),
            Binary::Min => {
                if b.re() < a.re() {
                    b
                } else {
                    a
                }
            }
            Binary::Max => {
                if b.re() > a.re() {
                    b
                } else {
                    a
                }
            }
        }
    }
}

/// One instruction of the stack machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Instr {
    /// Push state `i`.
    State(usize),
    /// Push control `j`.
    Control(usize),
    /// Push a constant.
    Const(f64),
    /// Negate the top.
    Neg,
    /// Apply a function to the top.
    Call(Function),
    /// Pop `b`, then `a`; push `a op b`.
    Op(Binary),
    /// `top + c`.
    AddConst(f64),
    /// `top * c`.
    MulConst(f64),
    /// `top / c`.
    DivConst(f64),
    /// `c - top`.
    ConstSub(f64),
    /// `c / top`.
    ConstDiv(f64),
    /// `top ^ n` for an integer `n`.
    PowInt(i32),
    /// `top ^ c` for a non-integer constant `c`.
    PowConst(f64),
}

/// A compiled expression: postfix instructions and the stack depth they need.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    code: Vec<Instr>,
    depth: usize,
}

/// The resolved, constant-folded tree between [`Ast`] and [`Program`].
#[derive(Debug, Clone, PartialEq)]
enum Node {
    Const(f64),
    X(usize),
    U(usize),
    Neg(Box<Node>),
    Call(Function, Box<Node>),
    Op(Binary, Box<Node>, Box<Node>),
}

fn resolve(ast: &Ast, names: &Names) -> Result<Node, ExprError> {
    Ok(match ast {
        Ast::Number(v) => Node::Const(*v),
        Ast::Name(name, column) => names.resolve(name).ok_or_else(|| ExprError::UnknownName {
            name: name.clone(),
            column: *column,
            known: names.known(),
        })?,
        Ast::Neg(a) => fold(Node::Neg(Box::new(resolve(a, names)?))),
        Ast::Binary(op, a, b) => {
            let op = match op {
                BinaryOp::Add => Binary::Add,
                BinaryOp::Sub => Binary::Sub,
                BinaryOp::Mul => Binary::Mul,
                BinaryOp::Div => Binary::Div,
                BinaryOp::Pow => Binary::Pow,
            };
            let (a, b) = (resolve(a, names)?, resolve(b, names)?);
            fold(Node::Op(op, Box::new(a), Box::new(b)))
        }
        Ast::Call(name, args, column) => call(name, args, *column, names)?,
    })
}

fn call(name: &str, args: &[Ast], column: usize, names: &Names) -> Result<Node, ExprError> {
    let arity = |expected: usize| {
        if args.len() == expected {
            Ok(())
        } else {
            Err(ExprError::Arity {
                function: name.to_string(),
                expected,
                found: args.len(),
                column,
            })
        }
    };
    let two = |op: Binary| -> Result<Node, ExprError> {
        arity(2)?;
        let (a, b) = (resolve(&args[0], names)?, resolve(&args[1], names)?);
        Ok(fold(Node::Op(op, Box::new(a), Box::new(b))))
    };
    match name {
        "pow" => two(Binary::Pow),
        "min" => two(Binary::Min),
        "max" => two(Binary::Max),
        _ => {
            let f = Function::from_name(name).ok_or_else(|| ExprError::UnknownFunction {
                name: name.to_string(),
                column,
            })?;
            arity(1)?;
            Ok(fold(Node::Call(f, Box::new(resolve(&args[0], names)?))))
        }
    }
}

/// Replace a node whose operands are all constants by its value.
fn fold(node: Node) -> Node {
    match &node {
        Node::Neg(a) => match **a {
            Node::Const(v) => Node::Const(-v),
            _ => node,
        },
        Node::Call(f, a) => match **a {
            Node::Const(v) => Node::Const(f.apply(v)),
            _ => node,
        },
        Node::Op(op, a, b) => match (&**a, &**b) {
            (Node::Const(x), Node::Const(y)) => Node::Const(op.apply(*x, *y)),
            _ => node,
        },
        _ => node,
    }
}

/// Emits postfix code for `node`; returns the stack depth it needs.
fn emit(node: &Node, code: &mut Vec<Instr>) -> usize {
    match node {
        Node::Const(v) => {
            code.push(Instr::Const(*v));
            1
        }
        Node::X(i) => {
            code.push(Instr::State(*i));
            1
        }
        Node::U(j) => {
            code.push(Instr::Control(*j));
            1
        }
        Node::Neg(a) => {
            let d = emit(a, code);
            code.push(Instr::Neg);
            d
        }
        Node::Call(f, a) => {
            let d = emit(a, code);
            code.push(Instr::Call(*f));
            d
        }
        Node::Op(op, a, b) => emit_op(*op, a, b, code),
    }
}

fn emit_op(op: Binary, a: &Node, b: &Node, code: &mut Vec<Instr>) -> usize {
    // One operand constant: a single instruction with the constant inside, no push.
    let with_const = match (op, a, b) {
        (Binary::Add, x, Node::Const(c)) | (Binary::Add, Node::Const(c), x) => {
            Some((x, Instr::AddConst(*c)))
        }
        (Binary::Mul, x, Node::Const(c)) | (Binary::Mul, Node::Const(c), x) => {
            Some((x, Instr::MulConst(*c)))
        }
        (Binary::Sub, x, Node::Const(c)) => Some((x, Instr::AddConst(-*c))),
        (Binary::Sub, Node::Const(c), x) => Some((x, Instr::ConstSub(*c))),
        (Binary::Div, x, Node::Const(c)) => Some((x, Instr::DivConst(*c))),
        (Binary::Div, Node::Const(c), x) => Some((x, Instr::ConstDiv(*c))),
        (Binary::Pow, x, Node::Const(c)) if c.fract() == 0.0 && c.abs() <= i32::MAX as f64 => {
            Some((x, Instr::PowInt(*c as i32)))
        }
        (Binary::Pow, x, Node::Const(c)) => Some((x, Instr::PowConst(*c))),
        _ => None,
    };
    if let Some((x, instr)) = with_const {
        let d = emit(x, code);
        code.push(instr);
        return d;
    }
    let da = emit(a, code);
    let db = emit(b, code);
    code.push(Instr::Op(op));
    da.max(db + 1)
}

impl Program {
    /// Resolves the names of `ast`, folds its constants and flattens it.
    pub fn compile(ast: &Ast, names: &Names) -> Result<Self, ExprError> {
        let node = resolve(ast, names)?;
        let mut code = Vec::new();
        let depth = emit(&node, &mut code);
        Ok(Program { code, depth })
    }

    /// The instructions, in execution order.
    pub fn instructions(&self) -> &[Instr] {
        &self.code
    }

    /// The stack depth the program needs.
    pub fn depth(&self) -> usize {
        self.depth
    }

    /// The value at `(x, u)`; `stack` is scratch space (cleared first, grown as needed).
    #[inline]
    pub fn eval<D: Scalar>(&self, x: &[D], u: &[D], stack: &mut Vec<D>) -> D {
        stack.clear();
        for instr in &self.code {
            let value = match *instr {
                Instr::State(i) => x[i],
                Instr::Control(j) => u[j],
                Instr::Const(c) => D::from(c),
                Instr::Op(op) => {
                    let b = pop(stack);
                    op.apply(pop(stack), b)
                }
                unary => {
                    let a = pop(stack);
                    match unary {
                        Instr::Neg => -a,
                        Instr::Call(f) => f.apply(a),
                        Instr::AddConst(c) => a + c,
                        Instr::MulConst(c) => a * c,
                        Instr::DivConst(c) => a / c,
                        Instr::ConstSub(c) => -a + c,
                        Instr::ConstDiv(c) => a.recip() * c,
                        Instr::PowInt(n) => a.powi(n),
                        Instr::PowConst(c) => a.powf(c),
                        _ => unreachable!("operands are handled above"),
                    }
                }
            };
            stack.push(value);
        }
        pop(stack)
    }
}

/// The top of the stack; the compiler's depth count guarantees there is one.
#[inline]
fn pop<D: Scalar>(stack: &mut Vec<D>) -> D {
    stack.pop().unwrap_or_else(D::zero)
}

#[cfg(test)]
mod tests {
    use super::super::parse::parse;
    use super::*;

    fn compile(text: &str) -> Result<Program, ExprError> {
        let states = ["x".to_string()];
        let controls = ["u".to_string()];
        let params = [("k".to_string(), 2.0)];
        let names = Names {
            states: &states,
            controls: &controls,
            params: &params,
        };
        Program::compile(&parse(text).unwrap(), &names)
    }

    fn value(text: &str, x: f64, u: f64) -> f64 {
        compile(text).unwrap().eval(&[x], &[u], &mut Vec::new())
    }

    #[test]
    fn arithmetic_functions_and_folding() {
        assert_eq!(value("k * x + u", 3.0, 1.0), 7.0);
        assert_eq!(value("2 - x", 0.5, 0.0), 1.5);
        assert_eq!(value("k / x", 4.0, 0.0), 0.5);
        assert_eq!(value("x^2 + pow(x, 3)", 2.0, 0.0), 12.0);
        assert_eq!(value("min(x, u) + max(x, u)", 1.0, 5.0), 6.0);
        assert_eq!(value("-x^2", 3.0, 0.0), -9.0);
        assert_eq!(value("x ^ u", 2.0, 3.0), 8.0);
        assert!(
            (value("sqrt(x) + exp(0) + log(x) + abs(-x)", 4.0, 0.0) - 7.0 - 4f64.ln()).abs()
                < 1e-15
        );
        assert!((value("sin(pi/2) + cos(0) + tanh(0) + tan(0)", 0.0, 0.0) - 2.0).abs() < 1e-15);
        // Parameters and constants fold: `k * k * 3 * x` is one constant times `x`.
        let p = compile("k * k * 3 * x").unwrap();
        assert_eq!(p.instructions(), &[Instr::State(0), Instr::MulConst(12.0)]);
        assert_eq!(p.depth(), 1);
        assert_eq!(compile("(x + u) * (x - u)").unwrap().depth(), 3);
    }

    #[test]
    fn name_function_and_arity_errors() {
        let e = compile("x + y").unwrap_err();
        assert_eq!(
            e,
            ExprError::UnknownName {
                name: "y".into(),
                column: 5,
                known: "x, u, k, pi".into()
            }
        );
        assert!(matches!(
            compile("sinh(x)"),
            Err(ExprError::UnknownFunction { column: 1, .. })
        ));
        assert!(matches!(
            compile("x + min(x)"),
            Err(ExprError::Arity {
                expected: 2,
                found: 1,
                column: 5,
                ..
            })
        ));
        assert!(matches!(
            compile("sin(x, u)"),
            Err(ExprError::Arity {
                expected: 1,
                found: 2,
                ..
            })
        ));
    }
}
