//! The layers of `robust-core` stay layers: a module never reaches up into one built on it.
//!
//! Reads every source file under `src/`, collects the crate-level modules each one names
//! (`crate::NAME`, `crate::{NAME, ..}`, and `super::NAME` from a folder's `mod.rs`), outside
//! comments and `#[cfg(test)]` test modules, and fails on the forbidden arrows below.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// `(module, modules it must not use, why)`.
const FORBIDDEN: &[(&str, &[&str], &str)] = &[
    (
        "linalg",
        &[
            "ipm",
            "nlp",
            "transcription",
            "robust",
            "policy",
            "model",
            "derivatives",
        ],
        "linear algebra knows matrices, not the solver or the program",
    ),
    (
        "ipm",
        &[
            "transcription",
            "robust",
            "policy",
            "model",
            "derivatives",
            "sim",
            "report",
            "plot",
        ],
        "the solver sees any NLP through nlp::NlpProblem only",
    ),
    (
        "nlp",
        &[
            "ipm",
            "transcription",
            "robust",
            "policy",
            "model",
            "derivatives",
        ],
        "the NLP interface is the bottom of the solver's stack",
    ),
    (
        "transcription",
        &["sim", "report", "plot", "lqr", "evaluate", "sweep"],
        "the program is built before anything evaluates it",
    ),
    (
        "robust",
        &["ipm", "transcription", "sim", "report", "plot"],
        "the robust term is per-stage mathematics",
    ),
    (
        "derivatives",
        &[
            "ipm",
            "transcription",
            "robust",
            "policy",
            "sim",
            "report",
            "plot",
        ],
        "derivatives know a model and a time step",
    ),
    (
        "model",
        &[
            "ipm",
            "transcription",
            "robust",
            "policy",
            "sim",
            "report",
            "plot",
        ],
        "a model is the top of the data flow",
    ),
    (
        "noise",
        &["ipm", "transcription", "sim", "report", "plot"],
        "the noise model is plain data for both the program and the simulation",
    ),
    (
        "sim",
        &["ipm", "report", "plot", "evaluate", "sweep"],
        "the simulation runs policies, it does not solve",
    ),
    (
        "evaluate",
        &["ipm", "report", "plot", "sweep"],
        "the evaluation runs a solved trajectory's policies, it does not solve",
    ),
    (
        "policy",
        &["ipm", "sim", "report", "plot", "lqr"],
        "a policy class is part of the program, evaluated elsewhere",
    ),
    (
        "sparse",
        &["ipm", "transcription", "robust", "policy", "model", "sim"],
        "the matrices of any NlpProblem, through its interface only",
    ),
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("read src/") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs")
            && path.file_name().is_some_and(|n| n != "tests.rs")
        {
            // `tests.rs` files are `#[cfg(test)] mod tests;`: test code, like inline tests.
            out.push(path);
        }
    }
}

/// The crate-level module a file belongs to: `ipm/kkt/mod.rs` -> `ipm`, `sim.rs` -> `sim`.
fn top_module(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).expect("a file under src/");
    let first = rel.components().next().expect("a path component");
    let name = first.as_os_str().to_string_lossy();
    name.trim_end_matches(".rs").to_string()
}

/// The text the compiler sees outside tests: comments and `#[cfg(test)] mod ...` blocks removed.
fn code_outside_tests(text: &str) -> String {
    let mut code = String::with_capacity(text.len());
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let trimmed = line.trim_start();
        if trimmed.starts_with("#[cfg(test)]")
            && lines
                .peek()
                .is_some_and(|next| next.trim_start().starts_with("mod "))
        {
            // `mod tests;` is a file of its own (read as a file, and skipped by its name);
            // an inline test module runs to the closing brace at its indentation.
            if lines
                .next()
                .is_some_and(|decl| decl.trim_end().ends_with(';'))
            {
                continue;
            }
            let indent = line.len() - trimmed.len();
            let close = format!("{}}}", " ".repeat(indent));
            for inner in lines.by_ref() {
                if inner == close {
                    break;
                }
            }
            continue;
        }
        if trimmed.starts_with("//") {
            continue;
        }
        let without_comment = match line.find("//") {
            Some(i) => &line[..i],
            None => line,
        };
        code.push_str(without_comment);
        code.push('\n');
    }
    code
}

fn identifier_at(s: &str) -> &str {
    let end = s
        .find(|c: char| !(c.is_alphanumeric() || c == '_'))
        .unwrap_or(s.len());
    &s[..end]
}

/// The crate-level modules named after `prefix` (`crate::`, or `super::` in a `mod.rs`).
fn modules_after(code: &str, prefix: &str, out: &mut BTreeSet<String>) {
    let mut rest = code;
    while let Some(i) = rest.find(prefix) {
        let before = rest[..i].chars().next_back();
        rest = &rest[i + prefix.len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            // Top-level names of a `{a, b::c, d::{e}}` group.
            let mut depth = 0usize;
            let mut at_name = true;
            for (j, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => at_name = true,
                    c if at_name && depth == 0 && !c.is_whitespace() => {
                        let name = identifier_at(&group[j..]);
                        if !name.is_empty() {
                            out.insert(name.to_string());
                        }
                        at_name = false;
                    }
                    _ => {}
                }
            }
        } else {
            let name = identifier_at(rest);
            if !name.is_empty() {
                out.insert(name.to_string());
            }
        }
    }
}

/// Every crate-level module named by the code of `file` (a path relative to `src/`).
fn uses(file: &Path, text: &str) -> BTreeSet<String> {
    let code = code_outside_tests(text);
    let mut names = BTreeSet::new();
    modules_after(&code, "crate::", &mut names);
    // `super::` is the crate root only in a top-level folder's `mod.rs`.
    if file.components().count() == 2 && file.file_name().is_some_and(|n| n == "mod.rs") {
        modules_after(&code, "super::", &mut names);
    }
    names.remove("self");
    names
}

/// The forbidden arrows among `(module, file, its uses)`.
fn violations(files: &[(String, PathBuf, BTreeSet<String>)]) -> Vec<String> {
    let mut found = Vec::new();
    for (module, file, names) in files {
        for (from, banned, why) in FORBIDDEN {
            if module != from {
                continue;
            }
            for name in names.iter().filter(|n| banned.contains(&n.as_str())) {
                found.push(format!("{} ({from}) uses {name}: {why}", file.display()));
            }
        }
    }
    found
}

#[test]
fn no_module_uses_a_layer_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut paths = Vec::new();
    rust_files(&src, &mut paths);
    paths.sort();
    assert!(paths.len() > 10, "found only {} source files", paths.len());
    let files: Vec<_> = paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).expect("read a source file");
            let rel = p.strip_prefix(&src).expect("under src/").to_path_buf();
            let names = uses(&rel, &text);
            (top_module(&src, p), rel, names)
        })
        .collect();
    let found = violations(&files);
    assert!(found.is_empty(), "forbidden imports:\n{}", found.join("\n"));
}

#[test]
fn the_scanner_sees_plain_grouped_and_nested_imports() {
    let text = "use crate::ipm::Settings;\nuse crate::{sim, transcription::{Scenario, Weight}};\n\
                let x = crate::robust::spectrum(&h);\nlet y = my_crate::plot::x;\n";
    let names = uses(Path::new("linalg/faer.rs"), text);
    let expected: BTreeSet<String> = ["ipm", "sim", "transcription", "robust"]
        .map(String::from)
        .into();
    assert_eq!(names, expected);
    let files = vec![("linalg".to_string(), PathBuf::from("linalg/faer.rs"), names)];
    let found = violations(&files);
    assert_eq!(found.len(), 3, "{found:?}");
}

#[test]
fn comments_and_test_modules_are_not_imports() {
    let text = "//! See [`crate::sim::compare`].\nuse crate::nlp::NlpProblem; // not crate::ipm\n\
                #[cfg(test)]\nmod tests {\n    use crate::transcription::Scenario;\n}\n";
    let names = uses(Path::new("ipm/core.rs"), text);
    assert_eq!(names, BTreeSet::from(["nlp".to_string()]));
}

#[test]
fn a_test_module_file_declaration_hides_nothing_after_it() {
    let text = "#[cfg(test)]\nmod tests;\nuse crate::sim::Policy;\n";
    let names = uses(Path::new("ipm/run.rs"), text);
    assert_eq!(names, BTreeSet::from(["sim".to_string()]));
}

#[test]
fn super_of_a_top_level_mod_rs_is_the_crate_root() {
    let text = "use super::transcription::Scenario;\n";
    let names = uses(Path::new("ipm/mod.rs"), text);
    assert_eq!(names, BTreeSet::from(["transcription".to_string()]));
    assert!(uses(Path::new("ipm/line_search.rs"), text).is_empty());
}
