//! Request decoding, validation and stepping with arbitrary input: CreateSession configs,
//! tensors, masks and seeds. Every failure must be a precise client error, never a panic or
//! INTERNAL. Run: `cargo fuzz run requests -- -max_total_time=60`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use uav_env_server::robustness::{Case, fuzz_limits, run};

fuzz_target!(|case: Case| {
    if let Err(bug) = run(&case, &fuzz_limits()) {
        panic!("{bug}");
    }
});
