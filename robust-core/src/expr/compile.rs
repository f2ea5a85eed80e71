//! Expression tree to flat instruction list, and its evaluation over any [`Scalar`].
//!
//! In: [`Ast`]s and the names they may use ([`Names`]: states, controls, parameters with their
//! current values). Out: a [`Program`], a flat list of register instructions in which every
//! parameter and every constant subexpression is already folded into one number and every
//! repeated subexpression is computed once, or an [`ExprError`] for an unknown name, an unknown
//! function or a wrong number of arguments. [`Program::eval_into`] runs the list over `f64` or a
//! dual number: one pass, no recursion, and (up to 16 registers) no allocation.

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

/// What one instruction computes; operands are register numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Instr {
    /// State `i`.
    State(usize),
    /// Control `j`.
    Control(usize),
    /// A constant.
    Const(f64),
    /// `-a`.
    Neg(usize),
    /// `f(a)`.
    Call(Function, usize),
    /// `a op b`.
    Op(Binary, usize, usize),
    /// `a + c`.
    AddConst(usize, f64),
    /// `a * c`.
    MulConst(usize, f64),
    /// `a / c`.
    DivConst(usize, f64),
    /// `c - a`.
    ConstSub(f64, usize),
    /// `c / a`.
    ConstDiv(f64, usize),
    /// `a ^ n` for an integer `n`.
    PowInt(usize, i32),
    /// `a ^ c` for a non-integer constant `c`.
    PowConst(usize, f64),
}

/// Compiled expressions: instructions in execution order, each writing one register, and the
/// registers that hold the results. A subexpression that occurs more than once (within one
/// expression or across the expressions compiled together) is computed once.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    code: Vec<(usize, Instr)>,
    outputs: Vec<usize>,
    registers: usize,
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

/// The program as a DAG: one step per distinct subexpression, operands by step number.
#[derive(Default)]
struct Dag {
    steps: Vec<Instr>,
    index: std::collections::HashMap<String, usize>,
}

impl Dag {
    /// The step computing `instr`, added unless an equal one exists.
    fn step(&mut self, instr: Instr) -> usize {
        // `{:?}` of an instruction is exact (f64's Debug round-trips) and cheap at this size.
        let key = format!("{instr:?}");
        if let Some(&i) = self.index.get(&key) {
            return i;
        }
        self.steps.push(instr);
        self.index.insert(key, self.steps.len() - 1);
        self.steps.len() - 1
    }

    fn node(&mut self, node: &Node) -> usize {
        let instr = match node {
            Node::Const(v) => Instr::Const(*v),
            Node::X(i) => Instr::State(*i),
            Node::U(j) => Instr::Control(*j),
            Node::Neg(a) => Instr::Neg(self.node(a)),
            Node::Call(f, a) => Instr::Call(*f, self.node(a)),
            Node::Op(op, a, b) => self.op(*op, a, b),
        };
        self.step(instr)
    }

    fn op(&mut self, op: Binary, a: &Node, b: &Node) -> Instr {
        // One operand constant: one instruction with the constant inside.
        match (op, a, b) {
            (Binary::Add, x, Node::Const(c)) | (Binary::Add, Node::Const(c), x) => {
                Instr::AddConst(self.node(x), *c)
            }
            (Binary::Mul, x, Node::Const(c)) | (Binary::Mul, Node::Const(c), x) => {
                Instr::MulConst(self.node(x), *c)
            }
            (Binary::Sub, x, Node::Const(c)) => Instr::AddConst(self.node(x), -*c),
            (Binary::Sub, Node::Const(c), x) => Instr::ConstSub(*c, self.node(x)),
            (Binary::Div, x, Node::Const(c)) => Instr::DivConst(self.node(x), *c),
            (Binary::Div, Node::Const(c), x) => Instr::ConstDiv(*c, self.node(x)),
            (Binary::Pow, x, Node::Const(c)) if c.fract() == 0.0 && c.abs() <= i32::MAX as f64 => {
                Instr::PowInt(self.node(x), *c as i32)
            }
            (Binary::Pow, x, Node::Const(c)) => Instr::PowConst(self.node(x), *c),
            _ => {
                let (a, b) = (self.node(a), self.node(b));
                Instr::Op(op, a, b)
            }
        }
    }
}

/// The operands of `instr`.
fn operands(instr: &Instr) -> impl Iterator<Item = usize> {
    let (a, b) = match *instr {
        Instr::State(_) | Instr::Control(_) | Instr::Const(_) => (None, None),
        Instr::Op(_, a, b) => (Some(a), Some(b)),
        Instr::Neg(a)
        | Instr::Call(_, a)
        | Instr::AddConst(a, _)
        | Instr::MulConst(a, _)
        | Instr::DivConst(a, _)
        | Instr::ConstSub(_, a)
        | Instr::ConstDiv(_, a)
        | Instr::PowInt(a, _)
        | Instr::PowConst(a, _) => (Some(a), None),
    };
    a.into_iter().chain(b)
}

/// `instr` with its operands renamed by `f`.
fn rename(instr: Instr, f: impl Fn(usize) -> usize) -> Instr {
    match instr {
        Instr::State(_) | Instr::Control(_) | Instr::Const(_) => instr,
        Instr::Neg(a) => Instr::Neg(f(a)),
        Instr::Call(g, a) => Instr::Call(g, f(a)),
        Instr::Op(op, a, b) => Instr::Op(op, f(a), f(b)),
        Instr::AddConst(a, c) => Instr::AddConst(f(a), c),
        Instr::MulConst(a, c) => Instr::MulConst(f(a), c),
        Instr::DivConst(a, c) => Instr::DivConst(f(a), c),
        Instr::ConstSub(c, a) => Instr::ConstSub(c, f(a)),
        Instr::ConstDiv(c, a) => Instr::ConstDiv(c, f(a)),
        Instr::PowInt(a, n) => Instr::PowInt(f(a), n),
        Instr::PowConst(a, c) => Instr::PowConst(f(a), c),
    }
}

/// Registers for the DAG's steps: a step's register is free again after its last use (results
/// are kept to the end), so the evaluation needs few of them.
fn allocate(steps: &[Instr], results: &[usize]) -> Program {
    let mut last_use: Vec<usize> = (0..steps.len()).collect();
    for (i, instr) in steps.iter().enumerate() {
        for a in operands(instr) {
            last_use[a] = i;
        }
    }
    for &r in results {
        last_use[r] = usize::MAX;
    }
    let mut register = vec![0; steps.len()];
    let mut free: Vec<usize> = Vec::new();
    let mut registers = 0;
    let mut code = Vec::with_capacity(steps.len());
    for (i, instr) in steps.iter().enumerate() {
        let renamed = rename(*instr, |a| register[a]);
        // Operands whose last use this is free their registers before the result takes one.
        for a in operands(instr) {
            if last_use[a] == i && !free.contains(&register[a]) {
                free.push(register[a]);
            }
        }
        register[i] = free.pop().unwrap_or_else(|| {
            registers += 1;
            registers - 1
        });
        code.push((register[i], renamed));
    }
    Program {
        code,
        outputs: results.iter().map(|&r| register[r]).collect(),
        registers,
    }
}

impl Program {
    /// Resolves the names of `ast`, folds its constants and flattens it.
    pub fn compile(ast: &Ast, names: &Names) -> Result<Self, ExprError> {
        Self::compile_all(std::slice::from_ref(ast), names).map_err(|(_, e)| e)
    }

    /// Compiles `asts` into one program with one result per expression, sharing their common
    /// subexpressions; an error comes with the index of the expression.
    pub fn compile_all(asts: &[Ast], names: &Names) -> Result<Self, (usize, ExprError)> {
        let nodes = asts
            .iter()
            .enumerate()
            .map(|(i, ast)| resolve(ast, names).map_err(|e| (i, e)))
            .collect::<Result<Vec<_>, _>>()?;
        let mut dag = Dag::default();
        let results: Vec<usize> = nodes.iter().map(|n| dag.node(n)).collect();
        Ok(allocate(&dag.steps, &results))
    }

    /// The instructions in execution order, with the register each writes.
    pub fn instructions(&self) -> &[(usize, Instr)] {
        &self.code
    }

    /// The number of registers the program needs.
    pub fn registers(&self) -> usize {
        self.registers
    }

    /// The number of results.
    pub fn outputs(&self) -> usize {
        self.outputs.len()
    }

    /// The first result at `(x, u)` (the value of a program compiled from one expression).
    #[inline]
    pub fn eval<D: Scalar>(&self, x: &[D], u: &[D]) -> D {
        let mut out = [D::zero()];
        self.eval_into(x, u, &mut out);
        out[0]
    }

    /// The results at `(x, u)` into `out` (as many as fit).
    #[inline]
    pub fn eval_into<D: Scalar>(&self, x: &[D], u: &[D], out: &mut [D]) {
        // Most programs need few registers: those live on the call stack, not the heap.
        const INLINE: usize = 16;
        if self.registers <= INLINE {
            self.run(x, u, &mut [D::zero(); INLINE], out);
        } else {
            self.run(x, u, &mut vec![D::zero(); self.registers], out);
        }
    }

    #[inline]
    fn run<D: Scalar>(&self, x: &[D], u: &[D], r: &mut [D], out: &mut [D]) {
        for &(dst, instr) in &self.code {
            r[dst] = match instr {
                Instr::State(i) => x[i],
                Instr::Control(j) => u[j],
                Instr::Const(c) => D::from(c),
                Instr::Neg(a) => -r[a],
                Instr::Call(f, a) => f.apply(r[a]),
                Instr::Op(op, a, b) => op.apply(r[a], r[b]),
                Instr::AddConst(a, c) => r[a] + c,
                Instr::MulConst(a, c) => r[a] * c,
                Instr::DivConst(a, c) => r[a] / c,
                Instr::ConstSub(c, a) => -r[a] + c,
                Instr::ConstDiv(c, a) => r[a].recip() * c,
                Instr::PowInt(a, n) => r[a].powi(n),
                Instr::PowConst(a, c) => r[a].powf(c),
            };
        }
        for (o, &reg) in out.iter_mut().zip(&self.outputs) {
            *o = r[reg];
        }
    }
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
        compile(text).unwrap().eval(&[x], &[u])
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
        assert_eq!(
            p.instructions(),
            &[(0, Instr::State(0)), (0, Instr::MulConst(0, 12.0))]
        );
        assert_eq!(p.registers(), 1);
        // `sin(x)` once for both uses; the registers of `x`, `sin(x)`, ... are reused.
        let p = compile("sin(x) * u + sin(x) / u").unwrap();
        let calls = p
            .instructions()
            .iter()
            .filter(|(_, i)| matches!(i, Instr::Call(..)))
            .count();
        assert_eq!((calls, p.instructions().len()), (1, 6));
        assert_eq!(
            value("sin(x) * u + sin(x) / u", 0.5, 2.0),
            0.5f64.sin() * 2.5
        );
        assert!(p.registers() <= 3);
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
