//! The macro's diagnostics: each `tests/ui/fail_*.rs` must fail to compile with the message of
//! its `.stderr` file. (The model that must compile is `everything.rs`, an ordinary test: a
//! passing ui case would make the harness build, not check, every dependency a second time.)

#[test]
fn ui() {
    let t = trybuild::TestCases::new();
    t.compile_fail("tests/ui/fail_*.rs");
}
