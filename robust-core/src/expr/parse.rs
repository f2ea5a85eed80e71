//! Text to expression tree: a tokenizer and a precedence-climbing parser.
//!
//! In: one expression as text (`"(torque - b*omega) / (m*l^2)"`). Out: an [`Ast`] whose leaves
//! are numbers and names (not yet resolved), or a [`ParseError`] naming the column and the token
//! where the text stops making sense. Precedence, loosest first: `+ -`, `* /`, unary `-`, `^`
//! (right-associative, so `-x^2 = -(x^2)` and `2^3^2 = 2^9`).

use thiserror::Error;

/// An expression tree as parsed; names are resolved later ([`super::compile`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Ast {
    /// A number literal.
    Number(f64),
    /// A name (state, control, parameter or constant) and its column.
    Name(String, usize),
    /// `-a`.
    Neg(Box<Ast>),
    /// `a op b`.
    Binary(BinaryOp, Box<Ast>, Box<Ast>),
    /// `name(args)` and the column of the name.
    Call(String, Vec<Ast>, usize),
}

/// The infix operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinaryOp {
    /// `+`.
    Add,
    /// `-`.
    Sub,
    /// `*`.
    Mul,
    /// `/`.
    Div,
    /// `^`.
    Pow,
}

/// Why a text is not an expression: where (1-based column, in characters), at which token, and
/// what would have made sense there.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("column {column}: unexpected {token}, expected {expected}")]
pub struct ParseError {
    /// 1-based column of the offending token, in characters.
    pub column: usize,
    /// The token as written (`` `)` ``), or `end of expression`.
    pub token: String,
    /// What the parser expected there.
    pub expected: &'static str,
}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Number(f64),
    Ident(String),
    Op(char),
    End,
}

#[derive(Debug, Clone)]
struct Spanned {
    token: Token,
    text: String,
    column: usize,
}

fn tokenize(text: &str) -> Result<Vec<Spanned>, ParseError> {
    let chars: Vec<char> = text.chars().collect();
    let mut tokens = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let start = i;
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        let token = if c.is_ascii_digit()
            || (c == '.' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit()))
        {
            i = number_end(&chars, i);
            let s: String = chars[start..i].iter().collect();
            let value = s.parse::<f64>().map_err(|_| ParseError {
                column: start + 1,
                token: format!("`{s}`"),
                expected: "a number such as 2, 0.5 or 1e-3",
            })?;
            Token::Number(value)
        } else if c.is_alphabetic() || c == '_' {
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            Token::Ident(chars[start..i].iter().collect())
        } else if "+-*/^(),".contains(c) {
            i += 1;
            Token::Op(c)
        } else {
            return Err(ParseError {
                column: start + 1,
                token: format!("`{c}`"),
                expected: "a number, a name, an operator (+ - * / ^) or a parenthesis",
            });
        };
        tokens.push(Spanned {
            token,
            text: chars[start..i].iter().collect(),
            column: start + 1,
        });
    }
    tokens.push(Spanned {
        token: Token::End,
        text: String::new(),
        column: chars.len() + 1,
    });
    Ok(tokens)
}

/// One past the last character of the number starting at `i` (digits, a point, an exponent).
fn number_end(chars: &[char], mut i: usize) -> usize {
    let digits = |i: &mut usize| {
        while *i < chars.len() && chars[*i].is_ascii_digit() {
            *i += 1;
        }
    };
    digits(&mut i);
    if chars.get(i) == Some(&'.') {
        i += 1;
        digits(&mut i);
    }
    if matches!(chars.get(i), Some('e' | 'E')) {
        let mut j = i + 1;
        if matches!(chars.get(j), Some('+' | '-')) {
            j += 1;
        }
        if chars.get(j).is_some_and(|d| d.is_ascii_digit()) {
            i = j;
            digits(&mut i);
        }
    }
    i
}

struct Parser {
    tokens: Vec<Spanned>,
    at: usize,
}

impl Parser {
    fn peek(&self) -> &Spanned {
        &self.tokens[self.at]
    }

    fn next(&mut self) -> Spanned {
        let t = self.tokens[self.at].clone();
        if self.at + 1 < self.tokens.len() {
            self.at += 1;
        }
        t
    }

    fn error(&self, expected: &'static str) -> ParseError {
        let t = self.peek();
        let token = match t.token {
            Token::End => "end of expression".to_string(),
            _ => format!("`{}`", t.text),
        };
        ParseError {
            column: t.column,
            token,
            expected,
        }
    }

    fn eat(&mut self, op: char) -> bool {
        if self.peek().token == Token::Op(op) {
            self.next();
            true
        } else {
            false
        }
    }

    /// `sum := product (('+' | '-') product)*`
    fn sum(&mut self) -> Result<Ast, ParseError> {
        let mut left = self.product()?;
        loop {
            let op = if self.eat('+') {
                BinaryOp::Add
            } else if self.eat('-') {
                BinaryOp::Sub
            } else {
                return Ok(left);
            };
            left = Ast::Binary(op, Box::new(left), Box::new(self.product()?));
        }
    }

    /// `product := unary (('*' | '/') unary)*`
    fn product(&mut self) -> Result<Ast, ParseError> {
        let mut left = self.unary()?;
        loop {
            let op = if self.eat('*') {
                BinaryOp::Mul
            } else if self.eat('/') {
                BinaryOp::Div
            } else {
                return Ok(left);
            };
            left = Ast::Binary(op, Box::new(left), Box::new(self.unary()?));
        }
    }

    /// `unary := ('-' | '+') unary | power`
    fn unary(&mut self) -> Result<Ast, ParseError> {
        if self.eat('-') {
            Ok(Ast::Neg(Box::new(self.unary()?)))
        } else if self.eat('+') {
            self.unary()
        } else {
            self.power()
        }
    }

    /// `power := atom ('^' unary)?` (right-associative through `unary`)
    fn power(&mut self) -> Result<Ast, ParseError> {
        let base = self.atom()?;
        if self.eat('^') {
            let exponent = self.unary()?;
            Ok(Ast::Binary(
                BinaryOp::Pow,
                Box::new(base),
                Box::new(exponent),
            ))
        } else {
            Ok(base)
        }
    }

    /// `atom := number | name | name '(' sum (',' sum)* ')' | '(' sum ')'`
    fn atom(&mut self) -> Result<Ast, ParseError> {
        const OPERAND: &str = "a number, a name, a function call or `(`";
        match self.peek().token.clone() {
            Token::Number(v) => {
                self.next();
                Ok(Ast::Number(v))
            }
            Token::Ident(name) => {
                let column = self.next().column;
                if !self.eat('(') {
                    return Ok(Ast::Name(name, column));
                }
                let mut args = vec![self.sum()?];
                while self.eat(',') {
                    args.push(self.sum()?);
                }
                if !self.eat(')') {
                    return Err(self.error("`,` or `)`"));
                }
                Ok(Ast::Call(name, args, column))
            }
            Token::Op('(') => {
                self.next();
                let inner = self.sum()?;
                if !self.eat(')') {
                    return Err(self.error("an operator or `)`"));
                }
                Ok(inner)
            }
            _ => Err(self.error(OPERAND)),
        }
    }
}

/// Parse one expression.
pub fn parse(text: &str) -> Result<Ast, ParseError> {
    let mut parser = Parser {
        tokens: tokenize(text)?,
        at: 0,
    };
    let ast = parser.sum()?;
    if parser.peek().token != Token::End {
        return Err(parser.error("an operator or the end of the expression"));
    }
    Ok(ast)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn num(v: f64) -> Box<Ast> {
        Box::new(Ast::Number(v))
    }

    #[test]
    fn precedence_and_associativity() {
        // -2^2 = -(2^2); 2^3^2 = 2^(3^2); 1 - 2 - 3 = (1 - 2) - 3.
        assert_eq!(
            parse("-2^2").unwrap(),
            Ast::Neg(Box::new(Ast::Binary(BinaryOp::Pow, num(2.0), num(2.0))))
        );
        assert_eq!(
            parse("2^3^2").unwrap(),
            Ast::Binary(
                BinaryOp::Pow,
                num(2.0),
                Box::new(Ast::Binary(BinaryOp::Pow, num(3.0), num(2.0)))
            )
        );
        assert_eq!(
            parse("1 - 2 - 3").unwrap(),
            Ast::Binary(
                BinaryOp::Sub,
                Box::new(Ast::Binary(BinaryOp::Sub, num(1.0), num(2.0))),
                num(3.0)
            )
        );
        assert_eq!(parse("1.5e-3").unwrap(), Ast::Number(1.5e-3));
        assert_eq!(parse(".5").unwrap(), Ast::Number(0.5));
    }

    #[test]
    fn errors_name_column_and_token() {
        let e = parse("omega + * 2").unwrap_err();
        assert_eq!((e.column, e.token.as_str()), (9, "`*`"));
        let e = parse("sin(theta").unwrap_err();
        assert_eq!((e.column, e.token.as_str()), (10, "end of expression"));
        let e = parse("a $ b").unwrap_err();
        assert_eq!((e.column, e.token.as_str()), (3, "`$`"));
        let e = parse("(a + b) c").unwrap_err();
        assert_eq!((e.column, e.token.as_str()), (9, "`c`"));
        assert_eq!(
            e.to_string(),
            "column 9: unexpected `c`, expected an operator or the end of the expression"
        );
        assert!(parse("").is_err());
    }
}
