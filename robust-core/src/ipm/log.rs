//! The iteration callback and IPOPT's text log.
//!
//! In: one [`IterationRecord`] per iteration and free-form lines (header, summary) from the
//! solver. Out: an [`Observer`] decision (continue or stop) and, for [`LogWriter`], IPOPT's log
//! written to any `std::io::Write`.

use std::io::Write;
use std::ops::ControlFlow;

use super::solution::IterationRecord;

/// Receives the solver's progress. Every method has a default, so an observer implements only
/// what it needs. `Send`, because the solve runs on a thread of rayon's pool
/// ([`super::solve_with`]).
pub trait Observer: Send {
    /// Called once per iteration (the starting point is iteration 0); `Break` stops the solve
    /// with [`super::Status::UserRequestedStop`].
    fn iteration(&mut self, record: &IterationRecord) -> ControlFlow<()> {
        let _ = record;
        ControlFlow::Continue(())
    }
    /// A line of the log that is not an iteration (header, derivative test, summary, EXIT).
    fn message(&mut self, line: &str) {
        let _ = line;
    }
}

/// An observer that does nothing; what [`super::solve`] uses.
#[derive(Debug, Default, Clone, Copy)]
pub struct Silent;

impl Observer for Silent {}

/// Writes IPOPT's iteration log: the column header every 10 iterations, one line per iteration,
/// and every message line. Write errors are ignored (a log must not stop a solve).
#[derive(Debug)]
pub struct LogWriter<W: Write> {
    out: W,
    lines: usize,
}

impl<W: Write> LogWriter<W> {
    /// A log writing to `out`.
    pub fn new(out: W) -> Self {
        LogWriter { out, lines: 0 }
    }

    /// The sink back.
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// IPOPT's column header.
pub const HEADER: &str =
    "iter    objective    inf_pr   inf_du lg(mu)  ||d||  lg(rg) alpha_du alpha_pr  ls";

/// `v` in C's `%.{prec}e` format (`1.2345000e+01`), which Rust's `{:e}` does not produce.
pub fn sci(v: f64, prec: usize) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let s = format!("{v:.prec$e}");
    match s.split_once('e') {
        Some((mant, exp)) => {
            let e: i32 = exp.parse().unwrap_or(0);
            let sign = if e < 0 { '-' } else { '+' };
            format!("{mant}e{sign}{:02}", e.abs())
        }
        None => s,
    }
}

/// One iteration line in IPOPT's layout.
pub fn format_record(r: &IterationRecord) -> String {
    let mut tag = r.tag.chars();
    let step_type = tag.next().unwrap_or(' ');
    let info: String = tag.collect();
    let rg = match r.lg_rg {
        Some(v) => format!("{v:5.1}"),
        None => "   - ".to_string(),
    };
    format!(
        "{:4}{}{:>14} {:>8} {:>8} {:5.1} {:>8} {} {:>8} {:>8}{}{:3}{}",
        r.iter,
        if r.restoration { 'r' } else { ' ' },
        sci(r.objective, 7),
        sci(r.inf_pr, 2),
        sci(r.inf_du, 2),
        r.lg_mu,
        sci(r.d_norm, 2),
        rg,
        sci(r.alpha_du, 2),
        sci(r.alpha_pr, 2),
        step_type,
        r.ls,
        info
    )
}

impl<W: Write + Send> Observer for LogWriter<W> {
    fn iteration(&mut self, record: &IterationRecord) -> ControlFlow<()> {
        if self.lines.is_multiple_of(10) {
            let _ = writeln!(self.out, "{HEADER}");
        }
        self.lines += 1;
        let _ = writeln!(self.out, "{}", format_record(record));
        ControlFlow::Continue(())
    }

    fn message(&mut self, line: &str) {
        let _ = writeln!(self.out, "{line}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c_style_exponent() {
        assert_eq!(sci(25.0, 7), "2.5000000e+01");
        assert_eq!(sci(0.0012, 2), "1.20e-03");
        assert_eq!(sci(0.0, 2), "0.00e+00");
        assert_eq!(sci(-1.5e-120, 2), "-1.50e-120");
    }

    #[test]
    fn line_layout_matches_ipopt() {
        let r = IterationRecord {
            iter: 1,
            objective: 17.011659,
            inf_pr: 0.783,
            inf_du: 16.4,
            lg_mu: -1.0,
            d_norm: 1.0,
            lg_rg: None,
            alpha_du: 0.994,
            alpha_pr: 1.0,
            ls: 1,
            tag: "f".into(),
            restoration: false,
        };
        assert_eq!(
            format_record(&r),
            "   1  1.7011659e+01 7.83e-01 1.64e+01  -1.0 1.00e+00    -  9.94e-01 1.00e+00f  1"
        );
        let mut log = LogWriter::new(Vec::new());
        let _ = log.iteration(&r);
        log.message("EXIT: Optimal Solution Found.");
        let text = String::from_utf8(log.into_inner()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], HEADER);
        assert!(lines[1].starts_with("   1 "));
        assert_eq!(lines[2], "EXIT: Optimal Solution Found.");
    }
}
