//! Proptest-style random requests in the normal test suite: the same driver as the cargo-fuzz
//! target, fed with random bytes. Every failure must be a precise client error.

use std::cell::Cell;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use uav_env_server::robustness::{case_from_bytes, fuzz_limits, run};

#[test]
fn random_requests_never_panic_or_fail_internally() {
    let mut runner = TestRunner::new(Config {
        cases: 400,
        ..Config::default()
    });
    let (created, calls, cases) = (Cell::new(0), Cell::new(0), Cell::new(0));
    runner
        .run(&prop::collection::vec(any::<u8>(), 0..2048), |bytes| {
            if let Some(case) = case_from_bytes(&bytes) {
                let outcome = run(&case, &fuzz_limits()).map_err(TestCaseError::fail)?;
                cases.set(cases.get() + 1);
                created.set(created.get() + usize::from(outcome.created));
                calls.set(calls.get() + outcome.ok_calls);
            }
            Ok(())
        })
        .expect("every random request gets a precise client error");
    let (created, calls, cases) = (created.get(), calls.get(), cases.get());
    eprintln!("{cases} cases, {created} sessions created, {calls} successful calls");
    assert!(
        created * 10 >= cases,
        "the generator must reach past CreateSession often"
    );
    assert!(calls > 2 * created, "and drive real steps");
}

/// Every corpus file of the fuzzer replays cleanly (the corpus lives in the repository).
#[test]
fn fuzz_corpus_replays() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/requests");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    let mut n = 0;
    for e in entries.flatten() {
        let bytes = std::fs::read(e.path()).expect("corpus file");
        if let Some(case) = case_from_bytes(&bytes) {
            assert!(run(&case, &fuzz_limits()).is_ok(), "{}", e.path().display());
        }
        n += 1;
    }
    eprintln!("replayed {n} corpus inputs");
}
